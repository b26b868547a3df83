#!/usr/bin/env bash
# The `sonotwin` Python package (python/: PyO3 + maturin) in this checkout's virtual
# environment `.venv/`, with the pinned packages of scripts/python-requirements.txt
# (Gymnasium, numpy, maturin; ~120 MB once). Idempotent: the environment is made once (again
# when the pins change); the package is rebuilt and reinstalled on every call, which costs a
# few seconds when target/ is up to date.
#
#   scripts/install_python.sh        # prints the venv's python
#
# The extension builds with the workspace's one profile (`dev`, pyproject.toml) into target/,
# so it shares every compiled crate with the tests and the CLI.
# SONOTWIN_PYTHON_VENV overrides the folder. Without a usable python3 the step warns and the
# Python tests skip, unless SONOTWIN_REQUIRE_PYTHON=1 (set by .ci/run), where it is an error.
set -euo pipefail

REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${SONOTWIN_PYTHON_VENV:-${REPO}/.venv}"
REQS="${REPO}/scripts/python-requirements.txt"
PYTHON="${PYTHON:-python3}"
STAMP="${VENV}/.requirements.sha256"

fail_or_warn() {
    if [[ "${SONOTWIN_REQUIRE_PYTHON:-}" == "1" ]]; then
        echo "install_python: $1 (SONOTWIN_REQUIRE_PYTHON=1)" >&2
        exit 1
    fi
    echo "install_python: WARNING: $1; the Python package is not installed and its tests skip" >&2
    exit 0
}

command -v "${PYTHON}" >/dev/null || fail_or_warn "${PYTHON} not found"
want="$(sha256sum "${REQS}" | cut -d' ' -f1)"
if ! [[ -x "${VENV}/bin/python" && -f "${STAMP}" && "$(cat "${STAMP}")" == "${want}" ]]; then
    rm -rf "${VENV}"
    "${PYTHON}" -m venv "${VENV}" >&2 || fail_or_warn "cannot make a virtual environment with ${PYTHON}"
    "${VENV}/bin/python" -m pip install -q --disable-pip-version-check -r "${REQS}" >&2 ||
        fail_or_warn "pip install -r ${REQS} failed"
    echo "${want}" >"${STAMP}"
fi
# `pip install ./python`, without build isolation (maturin is in the environment). On a fresh
# machine this is the first big build: cargo's progress lines show, the whole log is kept.
LOG="${REPO}/target/python-install.log"
mkdir -p "${REPO}/target"
if ! (cd "${REPO}" && PATH="${VENV}/bin:${PATH}" "${VENV}/bin/python" -m pip install -v \
    --disable-pip-version-check --no-build-isolation --no-deps --force-reinstall ./python \
    2>&1 | tee "${LOG}" | { grep --line-buffered -E '^ *(Compiling|Finished) ' || true; } >&2); then
    tail -n 40 "${LOG}" >&2
    fail_or_warn "pip install ./python failed (whole log: ${LOG})"
fi
echo "${VENV}/bin/python"
