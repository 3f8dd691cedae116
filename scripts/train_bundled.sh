#!/usr/bin/env bash
# Rebuilds the bundled checkpoints in models/checkpoints/ and their evaluation JSON from nothing:
# generate the data, train the detector, the crop classifier and the three relation heads,
# evaluate on held-out test-split objects. Takes about 3 hours on a 2-core CPU. Usage: bash scripts/train_bundled.sh [WORK]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-data}
ck=models/checkpoints
sl=.venv/bin/stacklens
mkdir -p "$work" "$ck/eval"

# Data: train split (2–5 objects), held-out test split (2–5 and 6–12 objects).
[ -d "$work/train" ] || $sl generate --out "$work/train" --n 1500 --seed 1 --split train --workers 2
# val split (unseen objects, not the test ones): used to choose the heads' settings
[ -d "$work/val" ] || $sl generate --out "$work/val" --n 150 --seed 4 --split val --workers 2
[ -d "$work/val_crowded" ] || $sl generate --out "$work/val_crowded" --n 60 --seed 5 --split val --objects 6 12 --workers 2
[ -d "$work/test" ] || $sl generate --out "$work/test" --n 300 --seed 2 --split test --workers 2
[ -d "$work/test_crowded" ] || $sl generate --out "$work/test_crowded" --n 120 --seed 3 --split test --objects 6 12 --workers 2

$sl train detector --data "$work/train" --out "$ck/detector.pt" --input rgbd --epochs 7 --seed 0 --threads 1
# The object model: depth segments + crop classifier (about 11 min on 2 idle cores).
$sl train classifier --data "$work/train" --out "$ck/classifier.pt" --epochs 30 --seed 0 --threads 2 \
  --balance 0.5 --jitter 0.1
# the three heads on features pooled once (writes $ck/vmrn.pt, gvmrn.pt, gsaged.pt)
$sl train relations --data "$work/train" --detector "$ck/detector.pt" --out "$ck" \
  --arch all --epochs 12 --seed 0 --threads 2

# "detected" = the bundled object model (classifier.pt); "detector" = the box detector
for arch in vmrn gvmrn gsaged; do
  $sl eval relations --data "$work/test" --relations "$ck/$arch.pt" --json "$ck/eval/$arch-detected.json"
  $sl eval relations --data "$work/test" --relations "$ck/$arch.pt" --detector "$ck/detector.pt" --json "$ck/eval/$arch-detector.json"
  $sl eval relations --data "$work/test" --relations "$ck/$arch.pt" --boxes gt --json "$ck/eval/$arch-gt.json"
  $sl eval relations --data "$work/test_crowded" --relations "$ck/$arch.pt" --boxes gt --json "$ck/eval/$arch-crowded-gt.json"
done
$sl eval relations --data "$work/test" --geometric --json "$ck/eval/geometric-detected.json"
$sl eval relations --data "$work/test" --geometric --detector "$ck/detector.pt" --json "$ck/eval/geometric-detector.json"
$sl eval relations --data "$work/test" --geometric --boxes gt --json "$ck/eval/geometric-gt.json"
$sl eval relations --data "$work/test_crowded" --geometric --boxes gt --json "$ck/eval/geometric-crowded-gt.json"
