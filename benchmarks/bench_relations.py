"""Relation-inference time per image for each head at 5, 10 and 20 objects, and what GVMRN's
relation filtering saves against all pairs (pairs kept and time, side by side).

    .venv/bin/python benchmarks/bench_relations.py [--repeats 30]

Feature maps are those of one 640×480 image at the detector's 320×240 input; boxes are laid
out like a generated scene (a few stacks spread over the table). Weights do not change the
timing, so freshly initialised heads are used. The heads take the depth descriptors as
the bundled ones do; computing those descriptors from a depth image is timed separately, on
generated test-split scenes of 5, 10 and 20 objects, for all pairs and for GVMRN's kept pairs.

The relation stage as the pipeline runs it is timed last, per bundled head, on a generated
20-object scene: depth descriptors, the head (OP2L + pair features + head), and the whole
``Pipeline._relations`` call (both, plus scattering into pair probabilities), with the
labelled boxes' instance masks and with box pixels (as for detected boxes).

    .venv/bin/python benchmarks/bench_relations.py --stage-only --threads 1 [--scene DIR]

``--scene``: a generated scene folder to reuse (generating 20 objects takes a minute);
``--trees``: the relation trees to time after the heads (default: the bundled ``trees``).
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


def cpu_ms(fn, repeats: int) -> float:
    """Median CPU time of this process per call: less swayed than wall time by other jobs
    on a shared machine (with one torch thread it is close to the unloaded wall time)."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        times.append((time.process_time() - t) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--stage-only", action="store_true",
                    help="only the relation stage of the bundled heads at 20 objects")
    ap.add_argument("--scene", type=Path, default=None,
                    help="a generated scene folder for the relation stage (default: generate one)")
    ap.add_argument("--trees", default="trees",
                    help="relation trees to time beside the heads (default: the bundled ones)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(describe())
    if args.stage_only:
        time_relation_stage(args.repeats, args.scene, trees=args.trees)
        return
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
    time_relation_stage(args.repeats, args.scene, trees=args.trees)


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


def print_stage_row(name: str, points: str, n_pairs: int, parts, repeats: int) -> None:
    """One table row: wall median (max) of the descriptors, the head and the whole stage, then
    their CPU medians."""
    wall = [time_ms(f, repeats) for f in parts]
    cpu = [cpu_ms(f, repeats) for f in parts]
    print(f"{name:<8}{points:<12}{n_pairs:>6}"
          + "".join(f"{med:>8.1f} ({mx:>4.0f})" for med, mx in wall)
          + f"{cpu[0]:>11.1f}{cpu[1]:>7.1f}{cpu[2]:>7.1f}")


def time_relation_stage(repeats: int, scene_dir: Path | None, n: int = 20,
                        trees: Path | str | None = "trees") -> None:
    """Descriptors, head and the whole ``Pipeline._relations`` of each bundled head, on the
    labelled boxes of a generated n-object scene (features from the head's own detector)."""
    import tempfile

    import numpy as np

    from models.pipeline import Pipeline, _label_objects
    from models.data import image_from_arrays
    from sim.generate import generate_scene

    with tempfile.TemporaryDirectory() as tmp:
        if scene_dir is None:
            scene_dir = generate_scene(Path(tmp), seed=7, index=n, objects=(n, n), split="test")
        scene, labels = Store(scene_dir.parent).load(scene_dir.name)
        depth = scene.depth_m()
        print(f"\nrelation stage, {scene_dir.name}: {len(labels.objects)} labelled objects, "
              f"median (max) ms of {repeats}")
        print("wall ms median (max), then CPU ms median")
        print(f"{'head':<8}{'points':<12}{'pairs':>6}{'descriptors':>14}{'head':>14}"
              f"{'_relations':>14}{'cpu: desc':>11}{'head':>7}{'_rel':>7}")
        for arch in ("vmrn", "gvmrn", "gsaged"):
            pipe = Pipeline(detector=None, relations=arch)
            fm = pipe.feature_model
            rgbd = pipe.feature_config.input == "rgbd"
            with torch.no_grad():
                img = image_from_arrays(scene.rgb(), depth if rgbd else None)
                images, _ = fm.transform([img])
                features = fm.backbone(images.tensors)
            size = tuple(images.image_sizes[0])
            scale = size[0] / img.shape[1]
            for points in ("masks", "box pixels"):
                objects = _label_objects(labels)
                if points == "box pixels":
                    objects.instance_ids = None
                boxes = objects.boxes
                b = torch.as_tensor(boxes * scale, dtype=torch.float32)
                pairs = pipe.relations.candidate_pairs(b, size).tolist()

                def descriptors():
                    return torch.from_numpy(depth_geometry_table(
                        scene, boxes, objects.instance_ids, pairs, depth))

                tables = [descriptors()]

                def stage():
                    return pipe._relations(features, size, scale, scene, depth, objects)

                def head():
                    return pipe.relations(features, [b], [size], tables)

                with torch.no_grad():
                    print_stage_row(arch, points, len(pairs), (descriptors, head, stage), repeats)
        assert np.isfinite(tables[0].numpy()).all()
        if trees is not None:
            time_tree_stage(trees, scene, labels, depth, repeats)


def time_tree_stage(trees: Path | str, scene, labels, depth, repeats: int) -> None:
    """The relation trees' stage: descriptors of every pair, the trees on the near pairs, and
    the whole ``Pipeline._tree_relations`` call."""
    import numpy as np

    from models.geometric import usable_instance_image
    from models.pipeline import Pipeline, _label_objects
    from models.relations.trees import near_pairs, pair_rows

    pipe = Pipeline(detector=None, relations=trees)
    size = (scene.camera.height, scene.camera.width)
    for points in ("masks", "box pixels"):
        objects = _label_objects(labels)
        if points == "box pixels":
            objects.instance_ids = None
        boxes = objects.boxes
        masks = usable_instance_image(scene, objects.instance_ids)  # read once, as predict does

        def descriptors():
            return depth_geometry_table(scene, boxes, objects.instance_ids, None, depth,
                                        instance_image=masks)

        table = descriptors()
        rows, pairs = pair_rows(table, boxes, size, near_pairs(table, pipe.trees.near_dm),
                                objects.categories, pipe.trees.vocabulary)

        def head():
            return pipe.trees.trees.pair_probabilities(rows)

        def stage():
            return pipe._tree_relations(scene, depth, objects, masks)

        print_stage_row("trees", points, len(pairs), (descriptors, head, stage), repeats)
    assert np.isfinite(stage()).all()


if __name__ == "__main__":
    main()
