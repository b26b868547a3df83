#!/usr/bin/env bash
# Campaign speed, old build against new: both 20-trial scripted-expert campaigns
# (scenarios/carotid.toml and scenarios/thyroid.toml, default threads) with each binary in turn,
# ROUNDS interleaved rounds, then the ratio of the medians and whether the trial records are
# identical (fields a binary does not write are left out of the comparison).
#
#   scripts/bench_campaigns.sh [ROUNDS] OLD_BINARY [NEW_BINARY]
#
# NEW_BINARY defaults to this tree's dev/test build (target/debug/sonotwin). For an old build, use
# a git worktree of the old commit built into its own target folder, e.g.
#   git worktree add /tmp/old <commit> && (cd /tmp/old && cargo build --bin sonotwin)
# Run on an otherwise idle machine: the figures are wall times.
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=3
if [[ "${1:-}" =~ ^[0-9]+$ ]]; then rounds=$1; shift; fi
old=${1:?usage: bench_campaigns.sh [ROUNDS] OLD_BINARY [NEW_BINARY]}
new=${2:-target/debug/sonotwin}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
declare -A times
for r in $(seq 1 "$rounds"); do
  for which in old new; do
    bin=${!which}
    start=$(date +%s.%N)
    for task in carotid thyroid; do
      "$bin" run "scenarios/$task.toml" --trials 20 --out "$out/$which-$task-$r.json" >/dev/null 2>&1
    done
    end=$(date +%s.%N)
    t=$(echo "$end - $start" | bc)
    times[$which]+="$t "
    printf 'round %d  %-3s  %6.2f s\n' "$r" "$which" "$t"
  done
done
median() { tr ' ' '\n' | grep -v '^$' | sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }
mo=$(echo "${times[old]}" | median)
mn=$(echo "${times[new]}" | median)
printf 'median: old %.2f s, new %.2f s, %.2fx faster\n' "$mo" "$mn" "$(echo "$mo / $mn" | bc -l)"
same=yes
for task in carotid thyroid; do
  # Compare the fields both builds write (a newer build may add fields to a record).
  keys=$(jq -c '[.trials[0] | keys[]]' "$out/old-$task-1.json")
  a=$(jq -c --argjson k "$keys" '[.trials[] | with_entries(select(.key as $x | $k | index($x)))]' "$out/old-$task-1.json" | sha256sum)
  b=$(jq -c --argjson k "$keys" '[.trials[] | with_entries(select(.key as $x | $k | index($x)))]' "$out/new-$task-1.json" | sha256sum)
  [[ "$a" == "$b" ]] || { same=no; echo "records differ: $task"; }
done
echo "records identical: $same"
[[ "$same" == yes ]]
