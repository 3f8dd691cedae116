"""How well and how fast the class-agnostic depth segments find the labelled objects.

Prints, for a folder of labelled scenes with instance masks: the share of objects that have a
segment at IoU ≥ 0.5 (any class: the segments have none), segments per object, and the time
per image of ``models.depth_segments.segment_objects``; then why the others are missed: *merged*
(≥ 70 % of the object's pixels in one larger segment, i.e. joined with a neighbour) or *split*
(no segment holds 70 %), and by category.

    .venv/bin/python benchmarks/bench_segments.py [--scenes DIR] [--limit N] [--merge CKPT|none]
        [--max-hidden-gap PX] [--no-split] [--no-final-merge] [--join-gate CKPT|none]

``--merge``: the learned merge step (default: the bundled ``models/checkpoints/merge.pt``);
``none`` measures the rule merge. ``--max-hidden-gap``: step 5's limit for pieces joined across
a gap that is all occluder (``SegmentConfig.max_hidden_gap_px``; 0 turns that part off).
``--no-split``: without step 4's split along concave creases (``SegmentConfig.split_creases``).
``--no-final-merge``: without step 6, the merge network's second look at the final segments
(``SegmentConfig.final_merge``). ``--join-gate``: step 5's gate (default: the bundled
``models/checkpoints/join_gate.pt``, with the learned merge); ``none`` joins every candidate
behind a common occluder, as before the gate.
"""
from __future__ import annotations

import argparse
import statistics
from collections import Counter
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotator import Store  # noqa: E402
from benchmarks.machine import describe  # noqa: E402
from models.depth_segments import SegmentConfig, segment_objects  # noqa: E402
from models.loading import load_named_join_gate, load_named_merge_net  # noqa: E402
import sample_scenes  # noqa: E402


def best_ious(segments: np.ndarray, instances: np.ndarray, ids: list[int]) -> list[float]:
    """Per labelled instance, the IoU of its best-overlapping segment."""
    n = int(segments.max())
    both = np.zeros((n + 1, int(instances.max()) + 1), np.int64)
    np.add.at(both, (segments.ravel(), instances.ravel().astype(np.int64)), 1)
    seg_area, inst_area = both.sum(1), both.sum(0)
    out = []
    for i in ids:
        inter = both[1:, i]
        union = seg_area[1:] + inst_area[i] - inter
        out.append(float((inter / np.maximum(union, 1)).max()) if n else 0.0)
    return out


def miss_kind(segments: np.ndarray, mask: np.ndarray) -> str:
    """Why an object has no segment at IoU ≥ 0.5: "merged" when one segment holds ≥ 70 % of its
    pixels (that segment is then much larger), else "split" (or not segmented at all)."""
    ids, counts = np.unique(segments[mask], return_counts=True)
    held = counts[ids > 0]
    return "merged" if len(held) and held.max() >= 0.7 * mask.sum() else "split"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, default=sample_scenes.path())
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--merge", default="bundled")
    ap.add_argument("--max-hidden-gap", type=int, default=SegmentConfig.max_hidden_gap_px)
    ap.add_argument("--no-split", action="store_true")
    ap.add_argument("--no-final-merge", action="store_true")
    ap.add_argument("--join-gate", default="bundled")
    args = ap.parse_args()
    config = SegmentConfig(max_hidden_gap_px=args.max_hidden_gap,
                           split_creases=not args.no_split, final_merge=not args.no_final_merge)
    print(describe())
    merge_net = load_named_merge_net(args.merge)
    join_gate = load_named_join_gate(args.join_gate) if merge_net is not None else None
    print("merge:", "rule" if merge_net is None else args.merge,
          f"· join gate {'none' if join_gate is None else args.join_gate}"
          f" · max hidden gap {config.max_hidden_gap_px} px"
          f" · crease split {'on' if config.split_creases and merge_net else 'off'}"
          f" · final merge {'on' if config.final_merge and merge_net else 'off'}")
    store = Store(args.scenes)
    keys = store.keys()[:args.limit]
    ious, times, n_segments = [], [], 0
    misses: Counter = Counter()
    missed_by_category: Counter = Counter()
    for key in keys:
        scene, labels = store.load(key)
        instances = scene.instances()
        rgb, depth = scene.rgb(), scene.depth_m()
        t = time.perf_counter()
        segments = segment_objects(rgb, depth, scene.camera, config, merge_net, join_gate)
        times.append((time.perf_counter() - t) * 1e3)
        n_segments += int(segments.max())
        objects = [o for o in labels.objects
                   if o.instance is not None and (instances == o.instance).any()]
        scene_ious = best_ious(segments, instances, [o.instance for o in objects])
        ious += scene_ious
        for o, v in zip(objects, scene_ious):
            if v < 0.5:
                misses[miss_kind(segments, instances == o.instance)] += 1
                missed_by_category[o.category] += 1
    found = np.mean(np.array(ious) >= 0.5)
    print(f"{len(keys)} scenes, {len(ious)} objects from {args.scenes}")
    print(f"objects found at IoU >= 0.5: {found:.3f}; segments per object "
          f"{n_segments / max(1, len(ious)):.2f}; median IoU {np.median(ious):.3f}")
    print(f"segment_objects: median {statistics.median(times):.1f} ms/image, "
          f"max {max(times):.1f} ms")
    print(f"missed {sum(misses.values())}: merged {misses['merged']}, split {misses['split']}; "
          "by category: " + ", ".join(f"{c} {k}" for c, k in missed_by_category.most_common()))


if __name__ == "__main__":
    main()
