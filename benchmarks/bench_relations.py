"""Relation-inference time per image for each head at 5, 10 and 20 objects, and what GVMRN's
relation filtering saves against all pairs (pairs kept and time, side by side).

    .venv/bin/python benchmarks/bench_relations.py [--repeats 30]

Feature maps are those of one 640×480 image at the detector's 320×240 input; boxes are laid
out like a generated scene (a few stacks spread over the table). Weights do not change the
timing, so freshly initialised heads are used. The heads take the depth descriptors as
the bundled ones do; computing those descriptors from a depth image is timed separately, on
generated test-split scenes of 5, 10 and 20 objects, for all pairs and for GVMRN's kept pairs.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from annotator import Store  # noqa: E402
from benchmarks.machine import describe  # noqa: E402
from models.depth_geometry import DEPTH_GEOMETRY_DIM, depth_geometry_table  # noqa: E402
from models.op2l import ObjectPairPooling, ordered_pairs  # noqa: E402
from models.relations import RelationConfig, RelationNet  # noqa: E402
from models.relations.filtering import keep_pairs  # noqa: E402


def scene_boxes(n: int, seed: int = 0) -> torch.Tensor:
    """n boxes in stacks of up to 3 around a few table spots (240×320 feature frame)."""
    g = torch.Generator().manual_seed(seed)
    boxes = []
    for k in range(n):
        stack, level = divmod(k, 3)
        cx = 30 + (stack * 53) % 260 + float(torch.rand(1, generator=g)) * 10
        cy = 60 + (stack * 37) % 150 - level * 12
        w, h = 30 + float(torch.rand(1, generator=g)) * 25, 25 + float(torch.rand(1, generator=g)) * 15
        boxes.append([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
    return torch.tensor(boxes).clamp(0, 320)


def time_ms(fn, repeats: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times), max(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(describe())
    feats = {k: torch.randn(1, 128, h, w) for k, (h, w) in {"0": (30, 40), "1": (15, 20), "2": (8, 10)}.items()}
    size = (240, 320)
    print(f"{'head':<18}{'objects':>8}{'pairs':>8}{'median ms':>11}{'max ms':>9}")
    for arch in ("vmrn", "gvmrn", "gsaged"):
        variants = [(arch, 0.05)] + ([("gvmrn (all pairs)", 10.0)] if arch == "gvmrn" else [])
        for name, delta in variants:
            net = RelationNet(RelationConfig(arch=arch, filter_delta=delta, depth_geometry=True)).eval()
            for n in (5, 10, 20):
                b = scene_boxes(n)
                kept = int(keep_pairs(b, ordered_pairs(n), size, delta).sum()) if arch == "gvmrn" \
                    else n * (n - 1)
                tables = [torch.randn(n, n, DEPTH_GEOMETRY_DIM)]
                with torch.no_grad():
                    med, mx = time_ms(lambda: net(feats, [b], [size], tables), args.repeats)
                print(f"{name:<18}{n:>8}{kept:>8}{med:>11.1f}{mx:>9.1f}")
    pool = ObjectPairPooling(["0", "1", "2"])
    with torch.no_grad():
        med, _ = time_ms(lambda: pool(feats, [scene_boxes(20)], [size]), args.repeats)
    print(f"of which OP2L pooling alone at 20 objects: {med:.1f} ms")
    time_depth_descriptors(max(3, args.repeats // 5))


def time_depth_descriptors(repeats: int) -> None:
    """Depth descriptors of detected-style boxes (box pixels) on generated scenes."""
    import tempfile

    import numpy as np

    from sim.generate import generate_scene

    print(f"\n{'depth descriptors':<18}{'objects':>8}{'pairs':>8}{'median ms':>11}{'max ms':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (5, 10, 20):
            folder = generate_scene(Path(tmp), seed=7, index=n, objects=(n, n), split="test")
            scene, labels = Store(folder.parent).load(folder.name)
            boxes = np.array([o.bbox for o in labels.objects], dtype=float)
            m = len(boxes)
            all_pairs = ordered_pairs(m)
            kept = all_pairs[keep_pairs(torch.as_tensor(boxes), all_pairs,
                                        (scene.camera.height, scene.camera.width), 0.05)]
            for name, pairs in (("all pairs", all_pairs), ("GVMRN kept", kept)):
                med, mx = time_ms(lambda: depth_geometry_table(scene, boxes, None, pairs.tolist()),
                                  repeats)
                print(f"{name:<18}{m:>8}{len(pairs):>8}{med:>11.1f}{mx:>9.1f}")


if __name__ == "__main__":
    main()
