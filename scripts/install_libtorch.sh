#!/usr/bin/env bash
# Installs libtorch 2.11.0 for `tch = "=0.24.0"` (the `worldmodel` crate) from the Python package
# index only: the index's `torch` wheel for linux x86-64 carries libtorch. Only what libtorch_cpu
# needs to load is installed (torch itself plus the small CUDA runtime and CUPTI wheels), without
# pip's dependency resolution. Idempotent: once installed, a re-run only checks and relinks.
#
#   scripts/install_libtorch.sh      # installs if needed; prints the libtorch folder
#
# Where things go:
#   ~/.cache/sonotwin/libtorch-2.11.0/torch/lib/libtorch_cpu.so   (shared by every clone, ~1.2 GB)
#   <repo>/.libtorch -> ~/.cache/sonotwin/libtorch-2.11.0           (what .cargo/config.toml names)
#
# `.cargo/config.toml` sets LIBTORCH to <repo>/.libtorch/torch; worldmodel/build.rs adds an rpath
# to its lib/ folder, so binaries and `cargo test` run without LD_LIBRARY_PATH.
# tch's build does no version check on this path: keep TORCH_VERSION and tch's pin together
# (tch 0.24 <-> torch 2.11.0, the torch our GPU hosts run). SONOTWIN_LIBTORCH_DIR overrides the cache.
set -euo pipefail

TORCH_VERSION="2.11.0"
CUDA_RUNTIME="13.0.96"
CUDA_CUPTI="13.0.85"
REPO="$(cd "$(dirname "$0")/.." && pwd)"
DEST="${SONOTWIN_LIBTORCH_DIR:-${HOME}/.cache/sonotwin/libtorch-${TORCH_VERSION}}"
PYTHON="${PYTHON:-python3}"
GUARD="${DEST}/torch/lib/libtorch_cpu.so"

link_into_repo() {
    if [[ -e "${REPO}/.libtorch" && ! -L "${REPO}/.libtorch" ]]; then
        echo "install_libtorch: ${REPO}/.libtorch exists and is not a link; remove it or point it at ${DEST}" >&2
        exit 1
    fi
    ln -sfn "${DEST}" "${REPO}/.libtorch"
}

if [[ -f "${GUARD}" ]]; then
    link_into_repo
    echo "${DEST}/torch"
    exit 0
fi

if ! command -v "${PYTHON}" >/dev/null; then
    echo "install_libtorch: ${PYTHON} not found (needed for pip)" >&2
    exit 1
fi

mkdir -p "$(dirname "${DEST}")"
# Install into a temporary sibling and move it into place only when complete, so an interrupted
# install never leaves a half-made folder behind the guard.
TMP="$(mktemp -d "$(dirname "${DEST}")/.libtorch-XXXXXX")"
trap 'rm -rf "${TMP}"' EXIT
"${PYTHON}" -m pip install --quiet --disable-pip-version-check --no-deps --no-compile --target "${TMP}" \
    "torch==${TORCH_VERSION}" "nvidia-cuda-runtime==${CUDA_RUNTIME}" "nvidia-cuda-cupti==${CUDA_CUPTI}" >&2
if [[ ! -f "${TMP}/torch/lib/libtorch_cpu.so" ]]; then
    echo "install_libtorch: the torch==${TORCH_VERSION} wheel gave no torch/lib/libtorch_cpu.so" >&2
    exit 1
fi
# libtorch_cpu finds the CUDA runtime pieces through its rpath ($ORIGIN/../../nvidia/...).
rm -rf "${DEST}"
chmod 755 "${TMP}"
mv "${TMP}" "${DEST}"
trap - EXIT
link_into_repo
echo "${DEST}/torch"
