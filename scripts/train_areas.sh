#!/usr/bin/env bash
# Rebuilds the bundled grasp-area (OGAG) net models/checkpoints/areas.pt and its held-out
# evaluation JSON: generated scenes (the first scenes of the model card's train / val / test
# sets), grasp labels from simulated Panda trials (finger contacts of the successful grasps),
# training on the train split, the contact threshold chosen on the val split (unseen objects),
# evaluation on the test split (held-out objects), with the true shape and with the completed
# partial view as input.
# Usage: bash scripts/train_areas.sh [WORK]   (about 45 min on the shared 2-core CPU)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-data/areas}
ck=models/checkpoints
sl=${STACKLENS:-.venv/bin/stacklens}
mkdir -p "$work" "$ck/eval"

scenes() {  # DIR N SEED SPLIT: generate, then label grasps (seed 0, 12 trials per object)
  [ -d "$1" ] && return
  $sl generate --out "$1" --n "$2" --seed "$3" --split "$4"
  $sl label-grasps "$1"
}
scenes "$work/train" 500 1 train
scenes "$work/val" 40 4 val
scenes "$work/test" 50 2 test

# two sittings of 4 epochs (≤ 14 min each here), the second continuing the first; the threshold
# is chosen on the val split after each
$sl train areas --data "$work/train" --val "$work/val" --out "$work/areas-sitting1.pt" --epochs 4 \
  --seed 0 --threads 1 --widths 8 16 --batch-size 8 --limit-minutes 14
$sl train areas --data "$work/train" --val "$work/val" --out "$ck/areas.pt" \
  --init "$work/areas-sitting1.pt" --epochs 4 --seed 1 --threads 1 --batch-size 8 --limit-minutes 13
$sl eval areas --data "$work/test" --model "$ck/areas.pt" --threads 1 \
  --json "$ck/eval/areas-test.json"
$sl eval areas --data "$work/test" --model "$ck/areas.pt" --completed --threads 1 \
  --json "$ck/eval/areas-test-completed.json"
$sl eval areas --data "$work/test" --model "$ck/areas.pt" --threshold 0 --threads 1 \
  --json "$ck/eval/areas-test-baseline.json"
$sl eval areas --data "$work/test" --model "$ck/areas.pt" --completed --threshold 0 --threads 1 \
  --json "$ck/eval/areas-test-completed-baseline.json"
