#!/usr/bin/env bash
# Installs the native and Python pieces Sonotwin needs, from the package registries only.
# Idempotent and cached under ~/.cache/sonotwin/, so repeated clones reuse the downloads.
#   - MuJoCo 3.17.0 (the second physics backend, linked by the `sim` crate)
#   - the RealMan vendor SDK `Robotic_Arm` (tests that drive serve-rm65 with the vendor's client)
#   - the Rerun 0.36.3 CLI/viewer (opening and checking .rrd recordings)
#   - libtorch 2.11.0 for tch 0.24 (the `worldmodel` crate: world model and learned policy)
#   - the interop readers (scripts/install_interop.sh): urdfdom's check_urdf (apt) and a venv with
#     Pinocchio, MuJoCo, safetensors, numpy and jsonschema, pinned (tests/interop_*.rs)
#   - Slurm and munge (apt; scripts/install_slurm.sh): the one-node cluster of tests/slurm.rs
#   - Chromium (apt; scripts/install_chromium.sh): the report's headless-browser test
# The `sonotwin` Python package (scripts/install_python.sh: `pip install ./python` into .venv/) is
# installed by scripts/test_python.sh, after the test build whose compiled crates it reuses; the
# main job does not need it.
set -euo pipefail
cd "$(dirname "$0")/.."
for s in install_mujoco.sh install_libtorch.sh install_vendor_sdk.sh install_rerun.sh install_interop.sh install_slurm.sh install_chromium.sh; do
  if [ -x "scripts/$s" ]; then
    "scripts/$s" >/dev/null
  fi
done
