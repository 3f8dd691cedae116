"""Per-object 3D stage time (voxelise + complete + grasp areas + PCA) with the bundled
checkpoints, over the labelled objects of the bundled sample scenes (masks from instances.png).

    .venv/bin/python benchmarks/bench_shape.py [--scenes DIR] [--threads 1] [--repeats 2]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotator import Store, depth_to_points_world, object_points  # noqa: E402
from benchmarks.machine import describe  # noqa: E402
from models.loading import bundled  # noqa: E402
from models.shape_stage import ShapeStage  # noqa: E402
import sample_scenes  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, default=sample_scenes.path())
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    ap.add_argument("--completion", type=Path, default=None,
                    help="completion checkpoint (default: the bundled one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    areas = bundled("areas")
    stage = ShapeStage.from_checkpoints(args.completion or bundled("completion"),
                                        areas if areas.exists() else None)
    store = Store(args.scenes)
    objects = []
    for key in store.keys()[:args.limit]:
        scene, labels = store.load(key)
        depth = scene.depth_m()  # also for the seen-free voxels of a net that reads them
        pts, flat = depth_to_points_world(depth, scene.camera)
        by_instance = object_points(pts, flat, scene.instances())
        objects += [(o.id, by_instance.get(o.instance, np.zeros((0, 3))), scene.camera.T_world_camera,
                     depth, scene.camera.K) for o in labels.objects]
    stage.run(*objects[0])  # warm-up
    per_step: dict[str, list[float]] = {}
    cpu0 = time.process_time()  # the process's own CPU time: robust to a shared machine's load
    for _ in range(args.repeats):
        for obj in objects:
            shape = stage.run(*obj)
            for k, v in shape.timings_ms.items():
                per_step.setdefault(k, []).append(v)
    cpu_ms = (time.process_time() - cpu0) * 1e3 / (len(objects) * args.repeats)
    print(describe())
    print(f"{len(objects)} objects × {args.repeats} repeats, areas model: {areas.exists()}, "
          f"load average {os.getloadavg()[0]:.1f}")
    for k, v in per_step.items():
        print(f"  {k:9s} median {statistics.median(v):7.1f} ms   mean {statistics.mean(v):7.1f} ms"
              f"   p90 {np.percentile(v, 90):7.1f} ms")
    print(f"  process CPU time per object (all steps, mean) {cpu_ms:.1f} ms")


if __name__ == "__main__":
    main()
