"""Depth segments + crop classifier: segmentation on analytic and generated scenes, the merge
rule, segment labels, the classifier overfitting a tiny set, exact resume, the pipeline."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Camera, Store, load_scene
from models.checkpoint import CheckpointError, load_checkpoint
from models.crop_classifier import (N_FEATURES, NONE, ClassifierConfig, build_crop_classifier,
                                    classify, scene_examples, segment_features)
from models.depth_segments import SegmentConfig, segment_objects
from models.loading import load_object_model
from models.segmenter import height_above_table
from models.train_classifier import build_examples, segment_labels, train_classifier
from scene_factory import default_camera, make_box_scene

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _best_ious(segments: np.ndarray, instances: np.ndarray, ids) -> list[float]:
    masks = [segments == v for v in range(1, int(segments.max()) + 1)]
    return [max([_iou(m, instances == i) for m in masks] or [0.0]) for i in ids]


def test_every_box_of_the_analytic_tower_is_its_own_segment(tmp_path: Path):
    scene = load_scene(make_box_scene(tmp_path, n_objects=4))
    inst = scene.instances()
    segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera)
    ids = [i for i in range(1, 5) if (inst == i).any()]
    assert min(_best_ious(segments, inst, ids)) > 0.9
    assert segments.max() == len(ids)
    assert (segments[inst == 0] == 0).mean() > 0.99  # the table is no segment
    sizes = np.bincount(segments.ravel())[1:]
    assert list(sizes) == sorted(sizes, reverse=True)  # numbered largest first


def _flat_camera(width: int = 40, height: int = 30) -> Camera:
    """Looking straight down from 1 m: depth 1 m is the table, less is above it."""
    K = np.array([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = 1.0
    return Camera(width, height, K, T)


def test_shading_is_merged_and_a_colour_change_is_not():
    cam = _flat_camera()
    depth = np.ones((30, 40))
    depth[5:25, 5:35] = 0.9  # one 10 cm slab
    rgb = np.zeros((30, 40, 3), np.uint8)
    rgb[5:25, 5:20] = (200, 60, 50)
    rgb[5:25, 20:35] = (100, 30, 25)  # the same colour in shadow: one object
    seg = segment_objects(rgb, depth, cam)
    assert seg.max() == 1 and (seg[5:25, 5:35] == 1).all()
    rgb[5:25, 20:35] = (50, 90, 200)  # another colour at the same height: two objects
    seg = segment_objects(rgb, depth, cam)
    assert seg.max() == 2
    assert len(set(np.unique(seg[5:25, 6:19]))) == 1 and len(set(np.unique(seg[5:25, 21:34]))) == 1


def _slab_behind_a_bar(width: int, bar: slice, far_colour=(200, 60, 50)):
    """A red slab (10 cm high) with a taller blue bar standing in front of its middle: the
    camera sees the slab in two pieces, one on each side of the bar."""
    depth = np.ones((30, width))
    rgb = np.zeros((30, width, 3), np.uint8)
    depth[5:25, 5:width - 5] = 0.9
    rgb[5:25, 5:width // 2] = (200, 60, 50)
    rgb[5:25, width // 2:width - 5] = far_colour
    depth[1:29, bar] = 0.8
    rgb[1:29, bar] = (40, 60, 200)
    return rgb, depth


def test_an_object_seen_on_both_sides_of_an_occluder_is_one_segment():
    rgb, depth = _slab_behind_a_bar(40, slice(17, 23))
    seg = segment_objects(rgb, depth, _flat_camera())
    assert seg.max() == 2  # the slab (both pieces) and the bar
    assert seg[15, 8] == seg[15, 32] != seg[15, 20]
    off = segment_objects(rgb, depth, _flat_camera(), SegmentConfig(join_occluded=False))
    assert off.max() == 3 and off[15, 8] != off[15, 32]
    rgb, depth = _slab_behind_a_bar(40, slice(17, 23), far_colour=(60, 200, 50))
    assert segment_objects(rgb, depth, _flat_camera()).max() == 3  # another colour: two objects


def test_pieces_further_apart_than_max_gap_are_joined_only_across_a_hidden_gap():
    rgb, depth = _slab_behind_a_bar(120, slice(30, 90))  # 60 px between the pieces
    cam = _flat_camera(120, 30)
    assert segment_objects(rgb, depth, cam).max() == 2  # the gap is all bar: hidden, joined
    assert segment_objects(rgb, depth, cam, SegmentConfig(max_hidden_gap_px=0)).max() == 3
    assert segment_objects(rgb, depth, cam,
                           SegmentConfig(max_gap_px=70, max_hidden_gap_px=0)).max() == 2
    # a window in the bar shows the table behind the gap: the slab cannot go on there
    depth[4:26, 50:70] = 1.0
    rgb[4:26, 50:70] = 0
    seg = segment_objects(rgb, depth, cam)
    assert seg.max() == 3 and seg[15, 20] != seg[15, 100]
    # wider than max_hidden_gap_px: not joined even behind one occluder
    rgb, depth = _slab_behind_a_bar(200, slice(30, 170))  # 140 px
    assert segment_objects(rgb, depth, _flat_camera(200, 30)).max() == 3


def test_empty_nan_and_tiny_inputs_give_no_segments():
    cam = _flat_camera()
    rgb = np.zeros((30, 40, 3), np.uint8)
    assert segment_objects(rgb, np.ones((30, 40)), cam).max() == 0  # empty table
    depth = np.full((30, 40), np.nan)
    assert segment_objects(rgb, depth, cam).max() == 0  # no reading anywhere
    depth = np.ones((30, 40))
    depth[10, 10] = 0.9  # one pixel is no object
    assert segment_objects(rgb, depth, cam).max() == 0
    f = segment_features(np.zeros((30, 40), bool), rgb, depth, height_above_table(depth, cam), cam)
    assert f.shape == (N_FEATURES,) and not f.any()


def test_generated_scenes_objects_are_found():
    """On PyBullet-rendered sample scenes most objects get a segment at IoU ≥ 0.5."""
    store = Store(SAMPLES)
    found = []
    for key in store.keys()[:8]:
        scene, labels = store.load(key)
        inst = scene.instances()
        segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera)
        ids = [o.instance for o in labels.objects if (inst == o.instance).any()]
        found += [iou >= 0.5 for iou in _best_ious(segments, inst, ids)]
    assert np.mean(found) > 0.85, np.mean(found)


def test_segment_labels_match_at_iou_half():
    inst = np.zeros((10, 10), np.uint16)
    inst[0:5, 0:5] = 3  # 25 px, category 2
    inst[5:10, 5:10] = 4  # 25 px, category 1
    seg = np.zeros((10, 10), np.int32)
    seg[0:5, 0:5] = 1  # exactly object 3
    seg[5:10, 5:8] = 2  # 15 of object 4's 25 px: IoU 0.6
    seg[5:10, 8:10] = 3  # the other 10 px: IoU 0.4 → none
    assert segment_labels(seg, inst, {3: 2, 4: 1}).tolist() == [2, 1, 0]
    assert segment_labels(seg, None, {}).tolist() == [0, 0, 0]


@pytest.fixture(scope="module")
def tiny_classifier(tmp_path_factory) -> tuple[Path, Path]:
    """A classifier fitted to three analytic views of the box tower (box / book / block)."""
    root = tmp_path_factory.mktemp("clf")
    data = root / "scenes"
    cams = [default_camera(), default_camera(eye=(-0.5, -0.35, 0.6)),
            default_camera(eye=(0.4, 0.5, 0.7))]
    for k, cam in enumerate(cams):
        make_box_scene(data, n_objects=4, scene_id=f"s{k}", camera=cam)
    out = root / "clf.pt"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train_classifier(data, out, epochs=40, batch_size=8, lr=3e-3)
    finally:
        torch.set_num_threads(threads)
    return data, out


def test_classifier_overfits_a_tiny_set(tiny_classifier):
    data, ckpt = tiny_classifier
    model, config = load_object_model(ckpt)
    assert config.classes[0] == NONE and config.categories == ["block", "book", "box"]
    assert_names_every_segment(model, config, data)


def assert_names_every_segment(model, config: ClassifierConfig, data: Path) -> None:
    """Every segment of every scene in ``data`` gets the class of the object it overlaps."""
    store = Store(data)
    index = {c: k + 1 for k, c in enumerate(config.categories)}
    for key in store.keys():
        scene, labels = store.load(key)
        segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera, config.segments)
        probs = classify(model, scene_examples(segments, scene.rgb(), scene.depth_m(),
                                               scene.camera, config))
        truth = segment_labels(segments, scene.instances(),
                               {o.instance: index[o.category] for o in labels.objects})
        assert (probs.argmax(1) == truth).all(), (key, probs.argmax(1), truth)


def test_examples_are_cached_and_hold_segments_and_true_masks(tiny_classifier):
    data, ckpt = tiny_classifier
    config = ClassifierConfig(**load_checkpoint(ckpt).config)
    examples = build_examples(data, config)
    assert list(data.glob(".crop-examples-*.npz"))
    assert examples.from_segments.sum() > 0 and (~examples.from_segments).sum() == 12
    assert examples.images.dtype == np.uint8 and examples.images.shape[1:] == (5, 64, 64)


def test_resume_is_exact(tiny_classifier, tmp_path: Path):
    data, _ = tiny_classifier
    torch.set_num_threads(1)
    whole = train_classifier(data, tmp_path / "a.pt", epochs=2, batch_size=8)
    first = train_classifier(data, tmp_path / "b.pt", epochs=2, batch_size=8, limit_minutes=0)
    assert first.epochs == 1 and (tmp_path / "b.pt.train-state").exists()
    resumed = train_classifier(data, tmp_path / "b.pt", epochs=2, batch_size=8)
    assert resumed.state_digest == whole.state_digest
    assert not (tmp_path / "b.pt.train-state").exists()


def test_fine_tuning_starts_from_the_init_and_keeps_its_categories(tiny_classifier, tmp_path):
    """``train_classifier(init=…)`` (``train classifier --init``): a fine-tune with a learning
    rate of 0 ends with the init's weights exactly (BatchNorm's running statistics still move);
    its categories come from the init even when the data would give others; a checkpoint of
    another kind is refused by name."""
    from models.loading import bundled

    data, ckpt = tiny_classifier
    torch.set_num_threads(1)
    train_classifier(data, tmp_path / "ft.pt", epochs=1, batch_size=8, lr=0.0, init=ckpt,
                     categories=["block"])
    model, config = load_object_model(ckpt)
    tuned = load_checkpoint(tmp_path / "ft.pt")
    for name, weight in model.named_parameters():
        assert torch.equal(tuned.state_dict[name], weight), name
    assert tuned.config["categories"] == config.categories
    assert tuned.metadata["init"] == str(ckpt)
    with pytest.raises(CheckpointError, match="expected a classifier checkpoint"):
        train_classifier(data, tmp_path / "bad.pt", epochs=1, init=bundled("gsaged"))


def test_fine_tuning_at_another_crop_size(tiny_classifier, tmp_path):
    """``train classifier --init CKPT --crop-px 96``: the examples are cut at the new size,
    the checkpoint records it, and the fine-tuned net still names every segment of the tiny
    set (the trunk ends in a global pool, so the init's weights carry over)."""
    data, ckpt = tiny_classifier
    torch.set_num_threads(1)
    out = tmp_path / "ft96.pt"
    train_classifier(data, out, epochs=8, batch_size=8, lr=1e-3, init=ckpt, crop_px=96)
    tuned = load_checkpoint(out)
    assert tuned.config["crop_px"] == 96 and tuned.metadata["crop_px"] == 96
    model, config = load_object_model(out)
    examples = build_examples(data, config)
    assert examples.images.shape[1:] == (5, 96, 96)
    assert_names_every_segment(model, config, data)
    with pytest.raises(ValueError, match="crop_px"):
        train_classifier(data, tmp_path / "bad.pt", epochs=1, crop_px=4)


def test_examples_cut_with_the_join_gate_have_their_own_cache(tiny_classifier, tmp_path):
    """``train classifier --join-gate``: the examples are the segments step 5 joins with the
    gate, cached apart from the ungated ones (a key of the gate's trees); a gate without the
    learned merge it judges is refused."""
    from models.join_gate import load_join_gate
    from models.loading import bundled, load_named_merge_net
    from models.train_classifier import _cache_path, merge_net_digest

    data, ckpt = tiny_classifier
    _, config = load_object_model(ckpt)
    gate = load_join_gate(bundled("join-gate"))
    assert gate.digest() == load_join_gate(bundled("join-gate")).digest()
    merge = load_named_merge_net("bundled")
    plain = build_examples(data, config, merge_net=merge)
    gated = build_examples(data, config, merge_net=merge, join_gate=gate)
    assert len(gated.labels) == len(plain.labels)  # the tiny scenes have nothing to join
    paths = {_cache_path(data, config, merge_net_digest(merge), d) for d in ("", gate.digest())}
    assert len(paths) == 2 and all(p.exists() for p in paths)
    with pytest.raises(ValueError, match="join_gate: the gate judges the learned merge"):
        train_classifier(data, tmp_path / "bad.pt", epochs=1, join_gate=bundled("join-gate"))


def test_pipeline_runs_on_a_classifier_checkpoint(tiny_classifier):
    from models.pipeline import Pipeline

    data, ckpt = tiny_classifier
    scene, labels = Store(data).load("s1")
    pred = Pipeline(detector=ckpt, relations="geometric").predict(scene)
    assert sorted(pred.categories) == sorted(o.category for o in labels.objects)
    assert set(np.unique(pred.instance_image)) - {0} == set(pred.object_ids)
    boxes, scores, cats = pred.all_detections
    assert len(boxes) == len(scores) == len(cats) >= 2 * len(pred.boxes)
    learned = Pipeline(detector=ckpt, relations="gsaged").predict(scene)
    n = len(learned.boxes)
    assert learned.pair_probs.shape == (n, n, 3) and n == len(labels.objects)


def test_a_classifier_checkpoint_is_an_object_model(tiny_classifier):
    from models.loading import bundled

    _, ckpt = tiny_classifier
    assert isinstance(load_object_model(ckpt)[1], ClassifierConfig)
    assert isinstance(load_object_model(ckpt)[1].segments, SegmentConfig)
    with pytest.raises(CheckpointError,
                       match="detector, segmenter, classifier or classifier-ensemble"):
        load_object_model(bundled("gsaged"))


def test_classifier_needs_categories():
    with pytest.raises(ValueError, match="at least one category"):
        build_crop_classifier(ClassifierConfig(categories=[]))


def test_class_weights_favour_rare_classes_and_average_one():
    from models.train_classifier import class_weights

    labels = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2, 2, 2, 2, 2])  # class 3 never occurs
    w = class_weights(labels, 4, 0.5)
    assert w[0] > w[1] > w[2] and w[3] == 0
    assert float(w[labels].mean()) == pytest.approx(1.0)
    assert torch.equal(class_weights(labels, 4, 0.0)[:3], torch.ones(3))


def test_augmentation_keeps_shape_and_range():
    from models.train_classifier import _augment

    images = torch.rand(6, 5, 64, 64)
    out = _augment(images, torch.Generator().manual_seed(0), jitter=0.1)
    assert out.shape == images.shape and out.min() >= 0 and out.max() <= 1
    # without jitter the height and mask channels are at most mirrored
    plain = _augment(images, torch.Generator().manual_seed(0), jitter=0.0)
    for a, b in zip(plain[:, 3:], images[:, 3:]):
        assert torch.equal(a, b) or torch.equal(a, b.flip(-1))


def test_train_classifier_command(tmp_path: Path):
    from app.cli import main

    for k, cam in enumerate([default_camera(), default_camera(eye=(-0.5, -0.35, 0.6))]):
        make_box_scene(tmp_path / "scenes", n_objects=3, scene_id=f"v{k}", camera=cam)
    out = tmp_path / "clf.pt"
    assert main(["train", "classifier", "--data", str(tmp_path / "scenes"), "--out", str(out),
                 "--epochs", "1", "--threads", "1", "--balance", "0.5", "--jitter", "0.1",
                 "--crop-px", "48"]) == 0
    ckpt = load_checkpoint(out)
    assert ckpt.kind == "classifier" and ckpt.metadata["epochs"] == 1
    assert ckpt.config["crop_px"] == 48
    assert ckpt.metadata["balance"] == 0.5 and ckpt.metadata["jitter"] == 0.1


def test_classifier_trains_on_several_folders(tmp_path: Path):
    """Two folders (e.g. weighted and category-balanced scenes): the examples of both, each
    folder with its own cache, the categories of both."""
    from app.cli import main

    make_box_scene(tmp_path / "a", n_objects=2, scene_id="a0")
    make_box_scene(tmp_path / "b", n_objects=3, scene_id="b0")
    out = tmp_path / "clf.pt"
    assert main(["train", "classifier", "--data", str(tmp_path / "a"), str(tmp_path / "b"),
                 "--out", str(out), "--epochs", "1", "--threads", "1"]) == 0
    ckpt = load_checkpoint(out)
    config = ClassifierConfig(**ckpt.config)
    both = [build_examples(tmp_path / d, config) for d in ("a", "b")]
    assert ckpt.metadata["examples"] == sum(len(e) for e in both)
    assert (~both[0].from_segments).sum() == 2 and (~both[1].from_segments).sum() == 3
    assert list((tmp_path / "a").glob(".crop-examples-*.npz"))
    assert list((tmp_path / "b").glob(".crop-examples-*.npz"))
    assert str(tmp_path / "a") in ckpt.metadata["data"] and str(tmp_path / "b") in ckpt.metadata["data"]


def test_bench_segments_names_why_an_object_is_missed():
    from benchmarks.bench_segments import miss_kind

    mask = np.zeros((10, 10), bool)
    mask[2:6, 2:6] = True
    merged = np.zeros((10, 10), np.int32)
    merged[1:9, 1:9] = 1  # one segment holds the object and a neighbour
    split = np.zeros((10, 10), np.int32)
    split[2:6, 2:4], split[2:6, 4:6] = 1, 2  # halves in two segments
    assert miss_kind(merged, mask) == "merged"
    assert miss_kind(split, mask) == "split"
    assert miss_kind(np.zeros((10, 10), np.int32), mask) == "split"  # not segmented at all
