"""The fast relation stage computes what the original one did: depth descriptors against a
copy of the original per-pair implementation, and the bundled heads' pair probabilities
against frozen outputs (tests/data/relfast_reference.npz). Those were first frozen from the
original code with the heads of then; when the bundled heads are replaced they are rewritten by
tests/data/make_relfast_reference.py (fifth session: heads with the near-pair filter)."""
from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Store
from models.depth_geometry import (DEPTH_GEOMETRY_DIM, ObjectCloud, depth_geometry_table,
                                   object_cloud, pair_depth_geometry)
from models.geometric import object_points, shared_tops, usable_instance_image

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "sample_scenes"
REFERENCE = Path(__file__).parent / "data" / "relfast_reference.npz"
_DM, _FAR_DM = 10.0, 1.0


# --- the original per-pair implementation (before relfast), kept verbatim as the reference ---
def _reference_pair(s: ObjectCloud, o: ObjectCloud) -> np.ndarray:
    if s.tree is None or o.tree is None:
        return np.concatenate([s.z * _DM, o.z * _DM, [0.0, _FAR_DM, 0, 0, 0, 0, 0, 0, _FAR_DM]])
    dist, nearest = o.tree.query(s.points, k=1, distance_upper_bound=_FAR_DM / _DM)
    k = int(np.argmin(dist))
    closest = min(float(dist[k]) * _DM, _FAR_DM)
    contact_dz = (s.points[k, 2] - o.points[nearest[k], 2]) * _DM if np.isfinite(dist[k]) else 0.0
    low_dist, _ = o.tree.query(s.low, k=1, distance_upper_bound=_FAR_DM / _DM)
    low_closest = min(float(low_dist.min()) * _DM, _FAR_DM) if len(low_dist) else _FAR_DM
    top_s, top_o = shared_tops(s.footprint, o.footprint)
    if len(top_s):
        diff = top_s - top_o
        higher, mean_diff = float(np.mean(diff > 0)), float(np.mean(diff)) * _DM
    else:
        higher = mean_diff = 0.0
    return np.concatenate([
        s.z * _DM, o.z * _DM,
        [(s.z[0] - o.z[2]) * _DM, closest,
         len(top_s) / len(s.footprint.cells), len(top_s) / len(o.footprint.cells), higher,
         mean_diff, float(np.linalg.norm(s.centre - o.centre)) * _DM, contact_dz, low_closest]])


def reference_pair_depth_geometry(clouds, pairs=None, from_masks=False) -> np.ndarray:
    n = len(clouds)
    table = np.zeros((n, n, DEPTH_GEOMETRY_DIM), dtype=np.float32)
    if pairs is None:
        pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    for i, j in pairs:
        table[i, j, :-1] = _reference_pair(clouds[i], clouds[j])
        table[i, j, -1] = float(from_masks)
    return table
# --- end of the reference ---


def sample_names() -> list[str]:
    return sorted(p.name for p in SAMPLES.iterdir() if (p / "scene.json").exists())


def scene_clouds(name: str, use_masks: bool, extra_boxes: int = 0) -> tuple[list, bool]:
    scene, labels = Store(SAMPLES).load(name)
    boxes = np.array([o.bbox for o in labels.objects], dtype=float)
    ids = [o.instance for o in labels.objects] if use_masks else None
    if extra_boxes:  # crowd the scene with random boxes (box pixels) to reach 20 objects
        rng = np.random.default_rng(len(name))
        xy = rng.uniform([0, 0], [560, 400], size=(extra_boxes, 2))
        wh = rng.uniform(30, 120, size=(extra_boxes, 2))
        boxes = np.concatenate([boxes, np.hstack([xy, xy + wh])])
    masks = usable_instance_image(scene, ids)
    points = object_points(scene.depth_m(), scene.camera, boxes, masks, ids, 4)
    return [object_cloud(p) for p in points], masks is not None


@pytest.mark.parametrize("name", sample_names())
def test_descriptors_match_the_original_on_sample_scenes(name):
    for use_masks in (True, False):
        clouds, from_masks = scene_clouds(name, use_masks)
        new = pair_depth_geometry(clouds, None, from_masks)
        old = reference_pair_depth_geometry(clouds, None, from_masks)
        assert np.abs(new - old).max() <= 1e-4


@pytest.mark.parametrize("name", sample_names()[::8])
def test_descriptors_match_the_original_at_20_objects(name):
    clouds, _ = scene_clouds(name, use_masks=False, extra_boxes=20)
    clouds = clouds[:20]
    clouds.append(object_cloud(np.zeros((0, 3))))  # an object without depth points
    new = pair_depth_geometry(clouds)
    old = reference_pair_depth_geometry(clouds)
    assert np.abs(new - old).max() <= 1e-4
    # the contact columns are exercised: some pairs touch, some are far
    assert (new[..., 7] < 0.1).sum() > len(clouds) and (new[..., 7] == 1.0).sum() > len(clouds)
    # and a subset of pairs (GVMRN's kept ones) leaves the others at zero
    pairs = [(0, 1), (3, 2), (5, 20), (20, 4)]
    sub = pair_depth_geometry(clouds, pairs)
    assert np.abs(sub - reference_pair_depth_geometry(clouds, pairs)).max() <= 1e-4
    assert np.count_nonzero(np.abs(sub).sum(-1)) <= len(pairs)


def test_descriptor_table_of_a_scene_matches_the_original():
    scene, labels = Store(SAMPLES).load("test-s3-00000")
    boxes = np.array([o.bbox for o in labels.objects], dtype=float)
    new = depth_geometry_table(scene, boxes)
    clouds = [object_cloud(p) for p in object_points(scene.depth_m(), scene.camera, boxes,
                                                     None, None, 4)]
    assert np.abs(new - reference_pair_depth_geometry(clouds)).max() <= 1e-4


def synthetic20_inputs():
    """Feature maps at the detector's 320×240 input, 20 boxes and a depth table, all fixed
    (seed 1): the synthetic case of the frozen reference."""
    from benchmarks.bench_relations import scene_boxes

    g = torch.Generator().manual_seed(1)
    feats = {k: torch.randn(1, 128, h, w, generator=g)
             for k, (h, w) in {"0": (30, 40), "1": (15, 20), "2": (8, 10)}.items()}
    table = torch.randn(20, 20, 16, generator=g)
    return feats, scene_boxes(20), table


@pytest.fixture(scope="module")
def reference():
    return np.load(REFERENCE)


@pytest.mark.parametrize("arch", ["vmrn", "gvmrn", "gsaged"])
def test_bundled_heads_pair_probabilities_unchanged(arch, reference):
    from models.pipeline import Pipeline
    from models.relations import pair_probabilities

    torch.set_num_threads(1)
    pipe = Pipeline(detector=None, relations=arch)
    store = Store(SAMPLES)
    for name in sample_names()[::3]:  # 8 of the 24 (all are in the reference file)
        scene, labels = store.load(name)
        probs = pipe.predict(scene, labels).pair_probs
        assert np.abs(probs - reference[f"{arch}/{name}"]).max() <= 1e-4, name
    # 20 boxes on random feature maps through the bundled head
    feats, boxes, table = synthetic20_inputs()
    with torch.no_grad():
        out = pipe.relations(feats, [boxes], [(240, 320)], [table])[0]
    probs = pair_probabilities(out, 20).numpy()
    assert np.abs(probs - reference[f"{arch}/synthetic20"]).max() <= 1e-4
