#!/usr/bin/env bash
# Rebuilds the bundled checkpoints in models/checkpoints/ and their evaluation JSON from nothing:
# generate the data, train the detector, the segments' merge step, the crop classifier and the
# three relation heads and the relation trees, evaluate on held-out test-split objects. About
# 3.2 hours on a 2-core CPU, summing the parts' times as measured (data about 30 min, detector 52,
# classifier 71 beside other jobs, heads 16, trees 8, evaluations about 15); never timed end to
# end in one run. Data folders that exist are kept, so a rerun after a stop resumes at the
# first model. Usage: bash scripts/train_bundled.sh [WORK]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-data}
ck=models/checkpoints
sl=.venv/bin/stacklens
mkdir -p "$work" "$ck/eval"

# Data: train split (2–5 objects; and category-balanced; and 6–12 objects), held-out test split
# (2–5 and 6–12 objects).
[ -d "$work/train" ] || $sl generate --out "$work/train" --n 1500 --seed 1 --split train --workers 2
[ -d "$work/train_balanced" ] || $sl generate --out "$work/train_balanced" --n 1500 --seed 7 --split train --balanced --workers 2
[ -d "$work/train_crowded" ] || $sl generate --out "$work/train_crowded" --n 300 --seed 6 --split train --objects 6 12 --workers 2
# more training scenes for the relation trees (2–5 and 6–12 objects, new seeds)
[ -d "$work/train_more" ] || $sl generate --out "$work/train_more" --n 1500 --seed 8 --split train --workers 2
[ -d "$work/train_crowded_more" ] || $sl generate --out "$work/train_crowded_more" --n 300 --seed 9 --split train --objects 6 12 --workers 2
[ -d "$work/train_extra" ] || $sl generate --out "$work/train_extra" --n 1500 --seed 10 --split train --workers 2
[ -d "$work/train_crowded_extra" ] || $sl generate --out "$work/train_crowded_extra" --n 300 --seed 11 --split train --objects 6 12 --workers 2
# val split (unseen objects, not the test ones): used to choose the heads' settings
[ -d "$work/val" ] || $sl generate --out "$work/val" --n 150 --seed 4 --split val --workers 2
[ -d "$work/val_crowded" ] || $sl generate --out "$work/val_crowded" --n 60 --seed 5 --split val --objects 6 12 --workers 2
# a larger val set (eleventh session): chose the trees' data and categories
[ -d "$work/val_more" ] || $sl generate --out "$work/val_more" --n 300 --seed 12 --split val --workers 2
[ -d "$work/val_crowded_more" ] || $sl generate --out "$work/val_crowded_more" --n 120 --seed 13 --split val --objects 6 12 --workers 2
[ -d "$work/test" ] || $sl generate --out "$work/test" --n 300 --seed 2 --split test --workers 2
[ -d "$work/test_crowded" ] || $sl generate --out "$work/test_crowded" --n 120 --seed 3 --split test --objects 6 12 --workers 2

$sl train detector --data "$work/train" --out "$ck/detector.pt" --input rgbd --epochs 7 --seed 0 --threads 1
# The depth segments' learned merge step (1 min): which touching pieces are one object
$sl train merge --data "$work/train" --out "$ck/merge.pt" --epochs 60 --seed 0 --threads 1
# The object model: depth segments + crop classifier, on the weighted, the balanced and the
# second weighted scenes, cut as the pipeline cuts them (learned merge, split along concave
# creases, pieces joined across occluders; 71 min with one thread beside other jobs). The
# bundled classifier c7 was trained before the crease split (nineteenth session), so a rerun
# gives a classifier cut with it, not c7 itself (model card).
$sl train classifier --data "$work/train" "$work/train_balanced" "$work/train_more" \
  --out "$ck/classifier.pt" --epochs 30 --seed 0 --threads 1 --balance 0.5 --jitter 0.1 \
  --merge "$ck/merge.pt"
# The gate of the segments' step 5, the join across an occluder (3 min): boosted trees on the
# candidate joins of the training scenes cut with the classifier's segment settings and the
# learned merge, labelled by the instance masks (twenty-ninth session)
$sl train join-gate --data "$work/train" "$work/train_more" "$work/train_balanced" \
  --out "$ck/join_gate.pt" --objects "$ck/classifier.pt" --merge "$ck/merge.pt" --seed 0
# the three heads on features pooled once (writes $ck/vmrn.pt, gvmrn.pt, gsaged.pt), on 2–5 and
# 6–12 object scenes; only pairs closer than 10 cm are scored; online examples are the box
# detector's matched detections (box pixels: better on val than the segments with their masks)
$sl train relations --data "$work/train" "$work/train_crowded" --detector "$ck/detector.pt" \
  --objects detector --near-dm 1.0 --out "$ck" --arch all --epochs 12 --seed 0 --threads 1
# the relation trees (the default relation stage; about 10 min): boosted trees on the 3D pair
# descriptors and the categories of the labelled objects and of the classifier's depth
# segments matched to them, and a second pass of 50 rounds that reads the first pass's
# answers for the rest of the scene
$sl train relations --arch trees --data "$work/train" "$work/train_more" "$work/train_extra" \
  "$work/train_crowded" "$work/train_crowded_more" "$work/train_crowded_extra" --out "$ck/trees.pt" \
  --objects "$ck/classifier.pt" --merge "$ck/merge.pt" --seed 0 --threads 1 \
  --second-pass --second-rounds 50

# "detected" = the bundled object model (classifier.pt); "detector" = the box detector
for arch in trees vmrn gvmrn gsaged; do
  $sl eval relations --data "$work/test" --relations "$ck/$arch.pt" --json "$ck/eval/$arch-detected.json"
  $sl eval relations --data "$work/test" --relations "$ck/$arch.pt" --detector "$ck/detector.pt" --json "$ck/eval/$arch-detector.json"
  $sl eval relations --data "$work/test" --relations "$ck/$arch.pt" --boxes gt --json "$ck/eval/$arch-gt.json"
  $sl eval relations --data "$work/test_crowded" --relations "$ck/$arch.pt" --boxes gt --json "$ck/eval/$arch-crowded-gt.json"
done
$sl eval relations --data "$work/test" --geometric --json "$ck/eval/geometric-detected.json"
$sl eval relations --data "$work/test" --geometric --detector "$ck/detector.pt" --json "$ck/eval/geometric-detector.json"
$sl eval relations --data "$work/test" --geometric --boxes gt --json "$ck/eval/geometric-gt.json"
$sl eval relations --data "$work/test_crowded" --geometric --boxes gt --json "$ck/eval/geometric-crowded-gt.json"
