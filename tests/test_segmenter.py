"""The RGB-D segmenter: targets, instances from maps, overfitting a tiny set, the pipeline."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Store, load_scene
from models.checkpoint import CheckpointError
from models.instances import instance_image, instances_from_maps
from models.loading import load_object_model, load_segmenter
from models.segmenter import SegmenterConfig, build_segmenter, height_above_table, segment
from models.train_segmenter import (boundary_map, load_segmenter_sample, segmenter_targets,
                                    train_segmenter)
from scene_factory import default_camera, make_box_scene


def _maps(ids: np.ndarray, classes: dict[int, int], n_classes: int, boundary: np.ndarray):
    """Confident per-pixel probabilities for a hand-made id image."""
    sem = np.full((n_classes + 1,) + ids.shape, 0.01)
    sem[0][ids == 0] = 0.99
    for inst, cls in classes.items():
        sem[cls + 1][ids == inst] = 0.99
    sem /= sem.sum(axis=0, keepdims=True)
    return sem, boundary.astype(np.float64)


def test_boundary_map_marks_only_object_object_edges():
    ids = np.zeros((6, 8), np.int32)
    ids[1:5, 1:4] = 1
    ids[1:5, 4:7] = 2
    b = boundary_map(ids)
    assert b[2, 3] == 1 and b[2, 4] == 1  # the shared edge, on both sides
    assert b[2, 1] == 0  # edge against the background is not a boundary
    assert b[0, 0] == 0


def test_targets_carry_classes_and_boundaries():
    inst = np.zeros((40, 40), np.uint16)
    inst[5:20, 5:20] = 3
    inst[5:20, 20:35] = 7
    sem, bnd = segmenter_targets(inst, {3: 1, 7: 2}, (20, 20))
    assert set(np.unique(sem)) == {0, 1, 2}
    assert bnd.sum() > 0 and bnd[:, 9:11].sum() == bnd.sum()


def test_two_touching_objects_split_at_the_boundary():
    ids = np.zeros((30, 40), np.int32)
    ids[5:25, 5:20] = 1
    ids[5:25, 20:35] = 2
    sem, _ = _maps(ids, {1: 0, 2: 0}, 2, np.zeros(ids.shape))
    assert len(instances_from_maps(sem, np.zeros(ids.shape))) == 1  # same class, no boundary
    found = instances_from_maps(sem, boundary_map(ids))
    assert len(found) == 2
    for inst in found:
        best = max(np.sum(inst.mask & (ids == k)) / np.sum(inst.mask | (ids == k)) for k in (1, 2))
        assert best > 0.9
        assert inst.category == 0 and inst.score > 0.9


def test_instance_category_is_the_majority_class_and_specks_are_dropped():
    ids = np.zeros((30, 30), np.int32)
    ids[5:25, 5:25] = 1
    sem, _ = _maps(ids, {1: 2}, 3, np.zeros(ids.shape))
    sem[:, 5:8, 5:8] = sem[:, 0:3, 0:3][:, :1, :1]  # a few background-looking pixels
    sem[:, 1, 1] = [0.02, 0.02, 0.9, 0.06]  # a one-pixel speck of class 1
    found = instances_from_maps(sem, np.zeros(ids.shape))
    assert len(found) == 1 and found[0].category == 2
    assert instances_from_maps(np.stack([np.ones((5, 5)), np.zeros((5, 5))]), np.zeros((5, 5))) == []
    image = instance_image(found, (60, 60))
    assert image.shape == (60, 60) and set(np.unique(image)) == {0, 1}


def test_height_above_table_is_zero_on_the_table(tmp_path: Path):
    scene = load_scene(make_box_scene(tmp_path, n_objects=3))
    depth = scene.depth_m()
    z = height_above_table(depth, scene.camera)
    table = (scene.instances() == 0) & (depth > 0)
    assert np.abs(z[table]).max() < 2e-3
    assert z[scene.instances() == 2].max() == pytest.approx(0.10, abs=3e-3)  # second box's top


@pytest.fixture(scope="module")
def tiny_segmenter(tmp_path_factory) -> tuple[Path, Path]:
    """A segmenter fitted to three analytic box scenes (small input, few channels)."""
    root = tmp_path_factory.mktemp("seg")
    data = root / "scenes"
    cams = [default_camera(), default_camera(eye=(-0.5, -0.35, 0.6)),
            default_camera(eye=(0.4, 0.5, 0.7))]
    for k, cam in enumerate(cams):
        make_box_scene(root / "views", n_objects=4, scene_id=f"s{k}", camera=cam)
    # each view 8 times: 8 steps of 3 images per epoch, so few epochs (and checkpoint saves)
    data.mkdir()
    for k in range(len(cams)):
        for copy in range(8):
            (data / f"s{k}-{copy}").symlink_to(root / "views" / f"s{k}")
    out = root / "seg.pt"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: threads only add synchronisation
    try:
        train_segmenter(data, out, epochs=30, batch_size=3, lr=1e-2, channels=[12, 16, 24, 32],
            input_size=(160, 120))
    finally:
        torch.set_num_threads(threads)
    return data, out


def test_segmenter_overfits_a_tiny_set(tiny_segmenter):
    """The per-pixel task is fitted: background vs objects and each object's category."""
    data, ckpt = tiny_segmenter
    model, config = load_segmenter(ckpt)
    store = Store(data)
    for key in ("s0-0", "s1-0", "s2-0"):
        scene, labels = store.load(key)
        semantic, boundary = segment(model, scene.rgb(), scene.depth_m(), scene.camera)
        target = load_segmenter_sample(store, key, config)
        best = semantic.argmax(0)
        assert np.mean((best > 0) == (target.semantic > 0)) > 0.97
        on_objects = target.semantic > 0
        assert np.mean(best[on_objects] == target.semantic[on_objects]) > 0.9
        # the boundaries between touching objects stand out from the objects' insides
        edge = target.boundary > 0
        assert boundary[edge].mean() > boundary[on_objects & ~edge].mean() + 0.2


def test_pipeline_runs_on_a_segmenter_checkpoint(tiny_segmenter):
    from models.pipeline import Pipeline

    data, ckpt = tiny_segmenter
    scene, labels = Store(data).load("s1-0")
    pred = Pipeline(detector=ckpt, relations="geometric").predict(scene, score_threshold=0.0)
    assert len(pred.boxes) >= 1
    assert pred.instance_image is not None
    assert set(np.unique(pred.instance_image)) - {0} == set(pred.object_ids)
    boxes, scores, cats = pred.all_detections
    assert len(boxes) == len(scores) == len(cats) >= 2 * len(pred.boxes)  # 1st and 2nd guesses
    learned = Pipeline(detector=ckpt, relations="gsaged").predict(scene, score_threshold=0.0)
    n = len(learned.boxes)
    assert learned.pair_probs.shape == (n, n, 3)


def test_object_model_checkpoints_load_by_kind(tiny_segmenter):
    from models.loading import bundled

    _, ckpt = tiny_segmenter
    assert isinstance(load_object_model(ckpt)[1], SegmenterConfig)
    assert not isinstance(load_object_model(bundled("detector"))[1], SegmenterConfig)
    with pytest.raises(CheckpointError,
                       match="detector, segmenter, classifier or classifier-ensemble"):
        load_object_model(bundled("gsaged"))


def test_segmenter_output_shapes():
    cfg = SegmenterConfig(categories=["a", "b"], width=64, height=48, channels=[4, 8, 8, 8])
    out = build_segmenter(cfg)(torch.zeros(2, 5, 48, 64))
    assert out["semantic"].shape == (2, 3, 24, 32) and out["boundary"].shape == (2, 24, 32)
