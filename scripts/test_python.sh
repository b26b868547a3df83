#!/usr/bin/env bash
# The Python package's tests (python/tests/, unittest): Gymnasium's own env checker on the
# environment, determinism, records against `sonotwin run`, the vector environment, bad input.
# Reinstalls the package from this tree first (scripts/install_python.sh; seconds when target/
# is up to date) and compares with the CLI built from the same tree (`cargo test` builds it).
# Without the Python environment the tests skip with a warning, unless SONOTWIN_REQUIRE_PYTHON=1
# (.ci/run), where that is a failure.
set -euo pipefail
cd "$(dirname "$0")/.."
python="$(scripts/install_python.sh)"
if [[ -z "${python}" ]]; then
    if [[ "${SONOTWIN_REQUIRE_PYTHON:-}" == "1" ]]; then
        echo "test_python: no Python environment (SONOTWIN_REQUIRE_PYTHON=1)" >&2
        exit 1
    fi
    echo "test_python: WARNING: no Python environment; the Python tests skip" >&2
    exit 0
fi
target="${CARGO_TARGET_DIR:-target}"
[[ -x "${target}/debug/sonotwin" ]] || cargo build --bin sonotwin
SONOTWIN_BIN="$(pwd)/${target}/debug/sonotwin" "${python}" -m unittest discover -s python/tests -v "$@"
