#!/usr/bin/env bash
# Reproduces the shipped visual policies, checkpoints/visual_{carotid,thyroid} (issue 15), on
# this machine's CPU (about 15 min per task on 2 cores; a GPU host uses it through libtorch's
# CUDA build, see the README). Every step is seeded: the same commands give the same files.
#
#   scripts/train_visual.sh [carotid|thyroid|both]     # default: both
#
# Per task:
#   1. DART data: the descent expert drives with noise (30 % random actions, lingering inside
#      goals) from starts 1.5x wider than the scenario's, on 120 new people from the phantom
#      generator (seeds 7000000..); the clean expert labels every decision.
#   2. round 0: the CNN trained on it (6 epochs).
#   3. three DAgger rounds: the previous round's policy drives 50 / 80 / 100 % of 1 s segments
#      on the same training people, the clean expert labels its states; the policy is trained
#      further on all the data so far (3 epochs each).
#   4. offline metrics on people never used for training (generated seeds 9000000..), then the
#      final round is copied to checkpoints/visual_<task>.
# Held-out people (the shipped test subjects) are never touched by any of it.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
tasks="${1:-both}"
[[ "$tasks" == both ]] && tasks="carotid thyroid"
run() { cargo run --quiet -- "$@"; }
for task in $tasks; do
  sc="scenarios/${task}_descent.toml"
  d="data/visual/${task}"
  mkdir -p "$d"
  echo "== ${task}: DART data"
  run dataset visual --scenario "$sc" --out "$d/dart" --trajectories 240 --seconds 60 \
    --subjects generated:7000000:120 --noise 0.3 --linger 0.8 --seed 7 --force
  run dataset visual --scenario "$sc" --out "$d/eval" --trajectories 24 --seconds 60 \
    --subjects generated:9000000:24 --noise 0.3 --linger 0.8 --seed 99 --force
  echo "== ${task}: round 0"
  run train visual --scenario "$sc" --data "$d/dart" --out "$d/round0" --epochs 6 --seed 1 --force
  data=(--data "$d/dart")
  shares=(0.5 0.8 1.0)
  for r in 1 2 3; do
    echo "== ${task}: DAgger round ${r} (learner share ${shares[$((r-1))]})"
    run dataset visual --scenario "$sc" --out "$d/dagger${r}" --trajectories 120 --seconds 60 \
      --subjects generated:7000000:120 --noise 0.1 --linger 0.8 --seed $((7 + r)) \
      --learner "$d/round$((r-1))" --learner-share "${shares[$((r-1))]}" --force
    data+=(--data "$d/dagger${r}")
    run train visual --scenario "$sc" "${data[@]}" --init "$d/round$((r-1))" --out "$d/round${r}" \
      --epochs 3 --lr 5e-4 --seed $((1 + r)) --force
  done
  run eval visual --model "$d/round0" --model "$d/round3" --data "$d/eval" \
    --out "results/visual_offline_${task}.json"
  cp "$d/round3.safetensors" "checkpoints/visual_${task}.safetensors"
  cp "$d/round3.toml" "checkpoints/visual_${task}.toml"
  echo "== ${task}: checkpoints/visual_${task}"
done
