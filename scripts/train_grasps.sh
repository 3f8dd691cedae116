#!/usr/bin/env bash
# Rebuilds the bundled grasp networks (models/checkpoints/grconvnet.pt, ggcnn.pt) and their
# evaluation JSON: generate scenes with simulated grasp labels (train split; held-out test-split
# objects), train both nets with one torch thread each, evaluate on the test split.
# Both learn from 1500 scenes (seventh session): GR-ConvNet 40 epochs, 82.5 min on one thread of
# the shared 2-core CPU beside other jobs; GG-CNN 120 epochs, 23 min; data 16 min, one worker.
# Usage: bash scripts/train_grasps.sh [WORK]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-data/grasps}
ck=models/checkpoints
sl=${STACKLENS:-.venv/bin/stacklens}
mkdir -p "$work" "$ck/eval"

[ -d "$work/train1500" ] || $sl generate --out "$work/train1500" --n 1500 --split train \
  --objects 1 3 --grasps --per-object 20 --workers 2 --seed 13
[ -d "$work/test" ] || $sl generate --out "$work/test" --n 60 --split test --objects 1 3 \
  --grasps --per-object 20 --workers 1 --seed 12

# GR-ConvNet with the reference loss; GG-CNN with angle/width losses on grasp pixels only (with
# the reference loss it reached 10.9 % / 12.5 % on the test split, see docs/notes/graspnets.md)
$sl train grasps --data "$work/train1500" --out "$ck/grconvnet.pt" --arch grconvnet \
  --channels 16 --input-size 96 --epochs 40 --seed 0 --threads 1 &
$sl train grasps --data "$work/train1500" --out "$ck/ggcnn.pt" --arch ggcnn --input-size 96 \
  --epochs 120 --seed 0 --threads 1 --grasp-pixels-only &
wait

for arch in grconvnet ggcnn; do
  $sl eval grasps --data "$work/test" --model "$ck/$arch.pt" --json "$ck/eval/$arch-test.json"
done
