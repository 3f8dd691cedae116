#!/usr/bin/env bash
# Rebuilds the bundled grasp networks (models/checkpoints/grconvnet.pt, ggcnn.pt) and their
# evaluation JSON: generate scenes with simulated grasp labels (train split; held-out test-split
# objects), train both nets with one torch thread each, evaluate on the test split.
# Both learn from 1500 scenes (seventh session): GR-ConvNet 40 epochs, 82.5 min on one thread of
# the shared 2-core CPU beside other jobs; GG-CNN 120 epochs, 23 min; data 16 min, one worker.
# Twelfth session: GR-ConvNet then fine-tuned in two sittings of 12 epochs on those scenes
# and 1500 more (18-20 min each here), each from the last; GG-CNN fine-tuned the same way was no
# better on val and is not. The val and the larger test sets choose and report (model card).
# Thirteenth session: the trial judge changed (fingers apart, not 10 % open), so this script's
# data now carry the new labels from the start; the bundled weights learned from the old
# judge's labels (a sitting on the new ones was no better on val; model card).
# Twenty-first session: one more GR-ConvNet sitting of 12 epochs (11.2 min here) on 1500 new
# scenes labelled with 60 simulated trials per object instead of 20 (denser labels: most of
# the collision-free candidates the sampler offers); the val, test and test_more sets are also
# relabelled that way into *_d60 copies, reported beside the 20-trial figures (model card).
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
[ -d "$work/train_more" ] || $sl generate --out "$work/train_more" --n 1500 --split train \
  --objects 1 3 --grasps --per-object 20 --workers 2 --seed 16
[ -d "$work/val_more" ] || $sl generate --out "$work/val_more" --n 300 --split val \
  --objects 1 3 --grasps --per-object 20 --workers 1 --seed 14
[ -d "$work/test_more" ] || $sl generate --out "$work/test_more" --n 300 --split test \
  --objects 1 3 --grasps --per-object 20 --workers 1 --seed 15
[ -d "$work/train1500_d60" ] || $sl generate --out "$work/train1500_d60" --n 1500 --split train \
  --objects 1 3 --grasps --per-object 60 --workers 2 --seed 13
# the evaluation sets with dense labels: the same scenes, relabelled with their own seeds
for pair in val_more:14 test:12 test_more:15; do
  set_=${pair%%:*}; seed=${pair##*:}
  [ -d "$work/${set_}_d60" ] || { cp -r "$work/$set_" "$work/${set_}_d60" && \
    $sl label-grasps "$work/${set_}_d60" --per-object 60 --seed "$seed"; }
done

# GR-ConvNet with the reference loss; GG-CNN with angle/width losses on grasp pixels only (with
# the reference loss it reached 10.9 % / 12.5 % on the test split, see docs/notes/graspnets.md)
$sl train grasps --data "$work/train1500" --out "$work/grconvnet-base.pt" --arch grconvnet \
  --channels 16 --input-size 96 --epochs 40 --seed 0 --threads 1 &
$sl train grasps --data "$work/train1500" --out "$ck/ggcnn.pt" --arch ggcnn --input-size 96 \
  --epochs 120 --seed 0 --threads 1 --grasp-pixels-only &
wait

init="$work/grconvnet-base.pt"
for k in $(seq 1 2); do
  $sl train grasps --data "$work/train1500" "$work/train_more" --out "$work/grconvnet-ft$k.pt" \
    --init "$init" --epochs 12 --lr 3e-4 --seed "$k" --threads 1
  init="$work/grconvnet-ft$k.pt"
done
$sl train grasps --data "$work/train1500_d60" --out "$work/grconvnet-d60.pt" --arch grconvnet \
  --init "$init" --epochs 12 --lr 3e-4 --seed 5 --threads 1
cp "$work/grconvnet-d60.pt" "$ck/grconvnet.pt"

[ -d data/graspview/iso100 ] || { $sl generate --out data/graspview/iso100 --n 100 --split test \
  --objects 1 1 --seed 21 && $sl label-grasps data/graspview/iso100 --per-object 20; }
# Isolated held-out objects of every category (iso100 holds only wide bases: a pile's first
# object is one), with 20-trial labels and a 60-trial copy (twenty-second session)
[ -d data/graspview/iso_all ] || { $sl generate --out data/graspview/iso_all --n 140 --split test \
  --objects 1 1 --balanced --lone-any-category --seed 22 && \
  $sl label-grasps data/graspview/iso_all --per-object 20; }
[ -d data/graspview/iso_all_d60 ] || { cp -r data/graspview/iso_all data/graspview/iso_all_d60 && \
  $sl label-grasps data/graspview/iso_all_d60 --per-object 60; }
for arch in grconvnet ggcnn ensemble; do
  $sl eval grasps --data "$work/test" --model "$arch" --json "$ck/eval/$arch-test.json"
  $sl eval grasps --data "$work/test_more" --model "$arch" --json "$ck/eval/$arch-test-more.json"
  $sl eval grasps --data data/graspview/iso100 --sim --model "$arch" \
    --json "$ck/eval/$arch-sim-iso100.json"
  $sl eval grasps --data data/graspview/iso_all --model "$arch" --json "$ck/eval/$arch-iso-all.json"
  $sl eval grasps --data data/graspview/iso_all --sim --model "$arch" \
    --json "$ck/eval/$arch-sim-iso-all.json"
done
$sl eval grasps --data data/graspview/iso_all_d60 --json "$ck/eval/ensemble-iso-all-d60.json"
$sl eval grasps --data "$work/test_d60" --json "$ck/eval/ensemble-test-d60.json"
$sl eval grasps --data "$work/test_more_d60" --json "$ck/eval/ensemble-test-more-d60.json"
