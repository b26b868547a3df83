#!/usr/bin/env bash
# The README's main job: the learned visual policy on 20 held-out carotid trials of the twin,
# with the descent expert, the scripted expert, random motion and the oracle-stop baselines on
# the same trials beside it, in one table (built-in defaults: the shipped checkpoint).
# It writes the results to results/main.json (each row also lands in the results store
# results/sonotwin-runs.sqlite, which `sonotwin history` reads) and the report, one page with
# figures, to results/report/index.html; a later run replaces both. Extra arguments go to
# `sonotwin run` (e.g. --trials 4; an --out or --report of your own replaces the default).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# The release profile. Measured from fresh clones on this 2-core machine (2026-12-24, README): the
# first run took 29 min 21 s on the dev/test profile and 15 min 33 s on release. Sharing the
# tests' build does not pay for a main job that much later; the records are the same in both.
out=(--out results/main.json)
report=(--report results/report)
for a in "$@"; do
  case "$a" in
    --out | --out=*) out=() ;;
    --report | --report=*) report=() ;;
  esac
done
exec cargo run --release --quiet -- run scenarios/carotid_visual.toml --baselines \
  --with scenarios/carotid.toml "${out[@]}" "${report[@]}" "$@"
