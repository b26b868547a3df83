#!/usr/bin/env bash
# Installs headless Chromium from the distribution's packages, for the report's browser test
# (tests/report.rs), which loads each report page with `chromium --headless --dump-dom` and
# checks that it logs no console message and that every figure is drawn.
# Idempotent: once installed, a re-run only checks.
#
# Without root (or sudo) the apt step is skipped with a warning, and the browser checks skip,
# unless SONOTWIN_REQUIRE_CHROMIUM=1 (set by .ci/run), where it is an error.
set -euo pipefail

PACKAGES=(chromium)

fail_or_warn() {
    if [[ "${SONOTWIN_REQUIRE_CHROMIUM:-}" == "1" ]]; then
        echo "install_chromium: $1 (SONOTWIN_REQUIRE_CHROMIUM=1)" >&2
        exit 1
    fi
    echo "install_chromium: WARNING: $1; the report's browser checks will skip" >&2
}

have() {
    command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1
}

if ! have; then
    sudo_=""
    [[ "$(id -u)" -eq 0 ]] || sudo_="sudo -n"
    if ! command -v apt-get >/dev/null 2>&1; then
        fail_or_warn "Chromium not found and no apt-get to install ${PACKAGES[*]}"
    elif ! { $sudo_ apt-get update -qq &&
        DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq --no-install-recommends \
            "${PACKAGES[@]}"; } >&2; then
        fail_or_warn "apt-get install ${PACKAGES[*]} failed"
    fi
fi
if have; then
    echo "chromium: $( (chromium --version || chromium-browser --version) 2>/dev/null | head -1)"
fi
