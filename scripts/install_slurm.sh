#!/usr/bin/env bash
# Installs Slurm and munge from the distribution's packages, for the cluster test
# (tests/slurm.rs), which starts its own one-node cluster (munged, slurmctld, slurmd on loopback,
# its own slurm.conf and munge key in a temporary folder) and stops it again. Nothing is started
# or configured here, and the system's own munge key and Slurm configuration are not used.
# Idempotent: once installed, a re-run only checks.
#
# Without root (or sudo) the apt step is skipped with a warning, and the test skips, unless
# SONOTWIN_REQUIRE_SLURM=1 (set by .ci/run), where it is an error.
set -euo pipefail

PACKAGES=(slurm-wlm munge)

fail_or_warn() {
    if [[ "${SONOTWIN_REQUIRE_SLURM:-}" == "1" ]]; then
        echo "install_slurm: $1 (SONOTWIN_REQUIRE_SLURM=1)" >&2
        exit 1
    fi
    echo "install_slurm: WARNING: $1; the Slurm test will skip" >&2
}

have_all() {
    for p in munged slurmctld slurmd sbatch; do
        command -v "$p" >/dev/null 2>&1 || [[ -x "/usr/sbin/$p" ]] || return 1
    done
}

if ! have_all; then
    sudo_=""
    [[ "$(id -u)" -eq 0 ]] || sudo_="sudo -n"
    if ! command -v apt-get >/dev/null 2>&1; then
        fail_or_warn "Slurm not found and no apt-get to install ${PACKAGES[*]}"
    elif ! { $sudo_ apt-get update -qq &&
        DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq --no-install-recommends \
            "${PACKAGES[@]}"; } >&2; then
        fail_or_warn "apt-get install ${PACKAGES[*]} failed"
    fi
fi
if have_all; then
    echo "slurm: $(slurmctld -V 2>/dev/null || echo installed)"
fi
