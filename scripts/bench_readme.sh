#!/usr/bin/env bash
# Regenerates the README's Performance table: every figure there comes from one of the commands
# below, printed with the date, the machine and its load so a reader can tell an idle run from a
# busy one. Run it on an otherwise idle machine (the figures are wall times).
#
#   scripts/bench_readme.sh [campaigns|images|benches|all]   (default: all)
#
# campaigns: both 20-trial scripted-expert campaigns (scenarios/carotid.toml, thyroid.toml), the
#            dev/test build the README's commands use, median of 3.
# images:    the same with a B-mode frame rendered every policy step (capture_images = "always").
# benches:   the criterion benches behind the step figures (cargo bench, release profile):
#            sim twin_rtf (rapier / MuJoCo step), phantoms (render, contact), robot_models (IK).
set -euo pipefail
cd "$(dirname "$0")/.."
what=${1:-all}
say() { printf '%s\n' "$*"; }
say "date: $(date -u '+%Y-%m-%d %H:%M UTC'); cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | xargs); cores: $(nproc)"
say "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
bin=target/debug/sonotwin
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

median() { sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }

# Both campaigns with the scenario files in $1 (a folder holding carotid.toml and thyroid.toml).
both_campaigns() {
  local dir=$1 tag=$2
  for r in 1 2 3; do
    local start end
    start=$(date +%s.%N)
    for task in carotid thyroid; do
      "$bin" run "$dir/$task.toml" --trials 20 --quiet --no-store --out "$out/$tag-$task-$r.json" >/dev/null
    done
    end=$(date +%s.%N)
    echo "$end - $start" | bc
  done | median
}

if [[ $what == campaigns || $what == images || $what == all ]]; then
  cargo build --quiet --bin sonotwin
fi
if [[ $what == campaigns || $what == all ]]; then
  t=$(both_campaigns scenarios plain)
  say "both 20-trial campaigns, dev/test build, scripted expert: median of 3 = ${t} s"
fi
if [[ $what == images || $what == all ]]; then
  # Copies of the two scenarios (they name no relative paths), each asking for a frame every
  # policy step.
  mkdir -p "$out/images"
  for task in carotid thyroid; do
    sed 's/^\[episode\]$/[episode]\ncapture_images = "always"/' "scenarios/$task.toml" \
      > "$out/images/$task.toml"
    grep -q '^capture_images = "always"' "$out/images/$task.toml"
  done
  t=$(both_campaigns "$out/images" images)
  say "the same with a frame rendered every policy step: median of 3 = ${t} s"
fi
if [[ $what == benches || $what == all ]]; then
  for b in "-p sim --bench twin_rtf" "-p phantoms" "-p robot_models"; do
    # shellcheck disable=SC2086
    cargo bench --quiet $b 2>&1 | grep -v -E '^(Benchmarking|Gnuplot|Found [0-9]+ outliers|  +[0-9]+ \(|WARNING)' || true
  done
fi
say "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
