#!/usr/bin/env bash
# Installs the field's own readers of Sonotwin's files, for the interop tests (tests/interop_*.rs),
# from the package registries only. Idempotent: once installed, a re-run only checks.
#   - urdfdom's `check_urdf` (Debian `liburdfdom-tools`, pinned): ROS's reference URDF parser,
#     the one RViz and MoveIt load the arm model with;
#   - a Python virtual environment with every package of scripts/interop-requirements.txt pinned:
#     Pinocchio (`pin`), MuJoCo 3.17.0 (the library the sim crate links), safetensors, numpy,
#     jsonschema (~600 MB once).
#
#   scripts/install_interop.sh        # installs if needed; prints the venv's python
#
# Where things go:
#   ~/.cache/sonotwin/interop-python/   (shared by every clone; SONOTWIN_INTEROP_VENV overrides)
#   its .requirements.sha256 records which requirements file it was built from: a changed pin
#   rebuilds it.
# The tests look for the interpreter in $SONOTWIN_INTEROP_PYTHON, then in this folder; for
# check_urdf on PATH. Without root (or sudo) the apt step is skipped with a warning, unless
# SONOTWIN_REQUIRE_INTEROP=1 (set by .ci/run), where it is an error.
set -euo pipefail

URDFDOM_DEB="liburdfdom-tools"
URDFDOM_VERSION="3.0.1-1"
REPO="$(cd "$(dirname "$0")/.." && pwd)"
REQS="${REPO}/scripts/interop-requirements.txt"
DEST="${SONOTWIN_INTEROP_VENV:-${HOME}/.cache/sonotwin/interop-python}"
PYTHON="${PYTHON:-python3}"
STAMP="${DEST}/.requirements.sha256"

fail_or_warn() {
    if [[ "${SONOTWIN_REQUIRE_INTEROP:-}" == "1" ]]; then
        echo "install_interop: $1 (SONOTWIN_REQUIRE_INTEROP=1)" >&2
        exit 1
    fi
    echo "install_interop: WARNING: $1; the interop tests that need it will skip" >&2
}

# --- check_urdf (Debian) ---
if ! command -v check_urdf >/dev/null 2>&1; then
    sudo_=""
    [[ "$(id -u)" -eq 0 ]] || sudo_="sudo -n"
    if ! command -v apt-get >/dev/null 2>&1; then
        fail_or_warn "check_urdf not found and no apt-get to install ${URDFDOM_DEB}"
    elif ! { $sudo_ apt-get update -qq &&
        $sudo_ apt-get install -y -qq --no-install-recommends \
            "${URDFDOM_DEB}=${URDFDOM_VERSION}"; } >&2; then
        fail_or_warn "apt-get install ${URDFDOM_DEB}=${URDFDOM_VERSION} failed"
    fi
fi

# --- the Python packages ---
want="$(sha256sum "${REQS}" | cut -d' ' -f1)"
if [[ -x "${DEST}/bin/python" && -f "${STAMP}" && "$(cat "${STAMP}")" == "${want}" ]] &&
    "${DEST}/bin/python" -c 'import pinocchio, mujoco, safetensors, numpy, jsonschema' 2>/dev/null; then
    echo "${DEST}/bin/python"
    exit 0
fi

if ! command -v "${PYTHON}" >/dev/null; then
    echo "install_interop: ${PYTHON} not found" >&2
    exit 1
fi

mkdir -p "$(dirname "${DEST}")"
# Built at a sibling path and moved into place only when complete, so an interrupted install never
# leaves a half-made venv behind the guard; a venv records its own path, so its scripts' shebangs
# are rewritten after the move.
TMP="$(mktemp -d "$(dirname "${DEST}")/.interop-python-XXXXXX")"
trap 'rm -rf "${TMP}"' EXIT
"${PYTHON}" -m venv "${TMP}/venv" >&2
"${TMP}/venv/bin/python" -m pip install --quiet --disable-pip-version-check --only-binary=:all: \
    -r "${REQS}" >&2
"${TMP}/venv/bin/python" -c 'import pinocchio, mujoco, safetensors, numpy, jsonschema' || {
    echo "install_interop: the packages of ${REQS} installed but do not import" >&2
    exit 1
}
echo "${want}" >"${TMP}/venv/.requirements.sha256"
rm -rf "${DEST}"
mv "${TMP}/venv" "${DEST}"
grep -rlI --null "${TMP}/venv" "${DEST}/bin" | xargs -0 -r sed -i "s|${TMP}/venv|${DEST}|g"
rm -rf "${TMP}"
trap - EXIT
echo "${DEST}/bin/python"
