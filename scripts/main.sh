#!/usr/bin/env bash
# The README's main job: the learned visual policy on 20 held-out carotid trials of the twin,
# with the descent expert, the scripted expert, random motion and the oracle-stop baselines on
# the same trials beside it, in one table (built-in defaults: the shipped checkpoint).
# Extra arguments go to `sonotwin run` (e.g. --trials 4 --out results.json).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# The dev/test profile, not --release: the twin's and the policies' crates are optimised in it
# (Cargo.toml), the records are the same bit for bit, and the README's test command then reuses
# this build instead of compiling everything a second time.
exec cargo run --quiet -- run scenarios/carotid_visual.toml --baselines \
  --with scenarios/carotid.toml "$@"
