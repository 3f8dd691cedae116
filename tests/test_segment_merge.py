"""The learned merge step of the depth segments (models.segment_merge, models.train_merge)."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from scipy import ndimage
import pytest
import torch

from annotator import Store, load_scene
from models.checkpoint import CheckpointError
from models.depth_segments import SegmentConfig, cut_pieces, join_pairs, segment_objects
from models.loading import bundled
from models.segment_merge import (N_FEATURES, MergeConfig, MergeNet, _piece_extremes,
                                  load_merge_net, same_object_targets, save_merge_net)
from models.train_merge import fit_merge_net, merge_examples, train_merge
from scene_factory import make_box_scene
from test_object_segments import _best_ious, _flat_camera

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


def test_piece_extremes_are_ndimages_maximum_and_minimum():
    rng = np.random.default_rng(0)
    labels = rng.choice([0, 1, 2, 5, 7], size=(40, 50)).astype(np.int32)  # 3, 4, 6: no pixel
    height = rng.normal(size=(40, 50)).astype(np.float32)
    index = np.arange(8)
    high, low = _piece_extremes(labels.ravel(), height.ravel(),
                                np.bincount(labels.ravel(), minlength=8))
    assert np.array_equal(high, np.asarray(ndimage.maximum(height, labels, index), np.float32))
    assert np.array_equal(low, np.asarray(ndimage.minimum(height, labels, index), np.float32))
    assert high[3] == low[3] == 0.0


def test_join_pairs_joins_chains_and_keeps_the_rest():
    labels = np.array([[1, 2, 3, 0, 4]], np.int32)
    out = join_pairs(labels, [(1, 2), (2, 3), (3, 4)], [True, True, False])
    assert out[0, 0] == out[0, 1] == out[0, 2] != out[0, 4] and out[0, 3] == 0


def test_targets_say_which_pieces_lie_on_one_instance():
    labels = np.array([[1, 1, 2, 2, 3, 3]], np.int32)
    instances = np.array([[5, 5, 5, 5, 7, 7]], np.uint16)
    assert list(same_object_targets(labels, instances, [(1, 2), (2, 3)])) == [1.0, 0.0]


def test_features_of_a_shaded_slab_and_of_two_slabs():
    """One slab whose halves differ in brightness only: one pair, depth-continuous."""
    cam = _flat_camera()
    depth = np.ones((30, 40))
    depth[5:25, 5:35] = 0.9
    rgb = np.zeros((30, 40, 3), np.uint8)
    rgb[5:25, 5:20] = (200, 60, 50)
    rgb[5:25, 20:35] = (100, 30, 25)
    cfg = SegmentConfig()
    from models.depth_segments import piece_pair_features

    pieces = cut_pieces(rgb, depth, cam, cfg)
    pairs, features = piece_pair_features(pieces, cam, cfg)
    assert len(pairs) == 1 and features.shape == (1, N_FEATURES)
    assert np.isfinite(features).all()
    assert features[0, 3] == pytest.approx(1.0)  # the whole border is continuous in depth
    assert features[0, 0] < 0.1  # (nearly) the same chromaticity
    # nothing above the table: no pieces at all
    assert cut_pieces(rgb, np.ones((30, 40)), cam, cfg) is None


def test_the_merge_net_overfits_a_tiny_set(tmp_path: Path):
    for key in ("val-s1-00000", "test-s2-00001", "test-s3-00000"):
        shutil.copytree(SAMPLES / key, tmp_path / key)
    features, targets = merge_examples(tmp_path, progress=False)
    assert len(features) == len(targets) > 5 and set(np.unique(targets)) <= {0.0, 1.0}
    net, history = fit_merge_net(features, targets, epochs=300, seed=0)
    assert history[-1] < history[0] / 3
    accuracy = ((net.probabilities(features) > 0.5) == (targets > 0.5)).mean()
    assert accuracy > 0.95


def test_checkpoint_round_trip_and_a_wrong_file(tmp_path: Path):
    net = MergeNet(MergeConfig(threshold=0.9, hidden=8))
    save_merge_net(net, tmp_path / "m.pt", {"command": "test"})
    back = load_merge_net(tmp_path / "m.pt")
    assert back.config.threshold == 0.9 and back.meta["command"] == "test"
    x = np.random.default_rng(0).normal(size=(4, N_FEATURES)).astype(np.float32)
    assert np.allclose(back.probabilities(x), net.eval().probabilities(x))
    torch.save({"kind": "detector"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="other.pt.*segment-merge"):
        load_merge_net(tmp_path / "other.pt")


def test_train_merge_command(tmp_path: Path):
    import subprocess
    import sys

    shutil.copytree(SAMPLES / "val-s1-00000", tmp_path / "data" / "val-s1-00000")
    cli = Path(sys.executable).with_name("stacklens")
    out = subprocess.run([str(cli), "train", "merge", "--data", str(tmp_path / "data"), "--out",
                          str(tmp_path / "m.pt"), "--epochs", "3"], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr
    assert load_merge_net(tmp_path / "m.pt").meta["pairs"] > 0


def test_bundled_merge_finds_the_sample_objects_and_keeps_the_tower():
    net = load_merge_net(bundled("merge"))
    store = Store(SAMPLES)
    found = {"rule": [], "learned": []}
    for key in store.keys():
        scene, labels = store.load(key)
        inst = scene.instances()
        ids = [o.instance for o in labels.objects if (inst == o.instance).any()]
        for name, merge in (("rule", None), ("learned", net)):
            segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera, None, merge)
            found[name] += [v >= 0.5 for v in _best_ious(segments, inst, ids)]
    assert np.mean(found["learned"]) >= np.mean(found["rule"]) and np.mean(found["learned"]) > 0.9


def test_bundled_merge_keeps_the_analytic_tower_apart(tmp_path: Path):
    scene = load_scene(make_box_scene(tmp_path, n_objects=4))
    inst = scene.instances()
    segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera, None,
                               load_merge_net(bundled("merge")))
    ids = [i for i in range(1, 5) if (inst == i).any()]
    assert min(_best_ious(segments, inst, ids)) > 0.9


def test_classifier_examples_from_learned_segments_have_their_own_cache(tmp_path: Path):
    from models.crop_classifier import ClassifierConfig
    from models.train_classifier import build_examples

    shutil.copytree(SAMPLES / "test-s2-00001", tmp_path / "test-s2-00001")
    config = ClassifierConfig(categories=["book", "box", "plate", "toy"])
    rule = build_examples(tmp_path, config)
    learned = build_examples(tmp_path, config, merge_net=load_merge_net(bundled("merge")))
    assert len(list(tmp_path.glob(".crop-examples-*.npz"))) == 2
    assert len(learned.labels) > 0 and len(rule.labels) > 0
    again = build_examples(tmp_path, config, merge_net=load_merge_net(bundled("merge")))
    assert np.array_equal(again.labels, learned.labels)  # read back from its cache


# -- step 4: splitting along concave creases ---------------------------------------------------


def test_concave_creases_mark_the_foot_of_a_box_on_a_box_and_not_its_faces():
    from models.depth_segments import concave_creases
    from scene_factory import BoxObject, default_camera, ray_cast

    camera = default_camera()
    tower = [BoxObject(1, "box", (-0.10, -0.08, 0.0), (0.10, 0.08, 0.06), (200, 60, 50)),
             BoxObject(2, "box", (-0.05, -0.04, 0.06), (0.05, 0.04, 0.12), (200, 60, 50))]
    depth, inst, _ = ray_cast(camera, tower)
    crease = concave_creases(depth, px=3, step=0.003)
    # a face is a plane: no crease inside either box away from its outline
    assert not (crease & ndimage.binary_erosion(inst == 2, iterations=4)).any()
    top_box_foot = ndimage.binary_dilation(inst == 2, iterations=4) & (inst == 1)
    assert (crease & top_box_foot).sum() > 50  # the fold where the upper box stands
    assert not crease[depth == 0].any()


def test_a_part_surrounded_by_another_is_joined_back_and_side_by_side_parts_are_not():
    from models.depth_segments import _enclosed_pairs

    ring = np.full((9, 9), 2, np.int32)
    ring[3:6, 3:6] = 1  # a tray's floor inside its walls
    assert (1, 2) in _enclosed_pairs(ring, 0.6) and (2, 1) not in _enclosed_pairs(ring, 0.6)
    side_by_side = np.zeros((9, 12), np.int32)
    side_by_side[2:7, 1:6], side_by_side[2:7, 6:11] = 1, 2  # a can beside a box
    assert _enclosed_pairs(side_by_side, 0.6) == []


def test_the_crease_split_finds_a_sample_object_the_merge_hides():
    """test-s3-00003: a yellow box standing on another yellow box (instances 8 on 4) is one
    segment without the crease split and two with it."""
    net = load_merge_net(bundled("merge"))
    scene, labels = Store(SAMPLES).load("test-s3-00003")
    inst = scene.instances()
    ious = {}
    for split in (False, True):
        segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera,
                                   SegmentConfig(split_creases=split), net)
        ious[split] = dict(zip((4, 8), _best_ious(segments, inst, (4, 8))))
    assert ious[False][4] < 0.5  # the lower box is lost in the pair's one segment
    assert min(ious[True].values()) > 0.9


@pytest.mark.parametrize("step, key", [("split_creases", "test-s3-00003"),
                                       ("final_merge", "test-s2-00003")])
def test_steps_4_and_6_need_the_learned_merge(step: str, key: str):
    """The crease split and the final merge ask the merge network; the rule merge has none,
    so they change nothing (on a scene where each changes the learned merge's segments)."""
    scene = load_scene(SAMPLES / key)
    args = scene.rgb(), scene.depth_m(), scene.camera
    assert np.array_equal(segment_objects(*args, SegmentConfig(**{step: True})),
                          segment_objects(*args, SegmentConfig(**{step: False})))


def test_the_final_merge_joins_a_sample_objects_two_segments():
    """test-s2-00003: step 3 keeps two pieces of its second object apart; the merge network's
    second look at the final segments (step 6) joins them, and no other object loses."""
    net = load_merge_net(bundled("merge"))
    scene, labels = Store(SAMPLES).load("test-s2-00003")
    inst, ids = scene.instances(), [o.instance for o in labels.objects]
    ious = {}
    for final in (False, True):
        segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera,
                                   SegmentConfig(final_merge=final), net)
        ious[final] = np.array(_best_ious(segments, inst, ids))
    assert ious[False][1] < 0.6 and ious[True][1] > 0.9
    assert np.all(ious[True] >= ious[False] - 0.01)


def test_pipeline_options_turn_segment_steps_off_and_never_on():
    from models.pipeline import Pipeline

    segments = lambda **kw: Pipeline(relations="geometric", **kw).classifier.config.segments  # noqa: E731
    assert segments().final_merge and segments().split_creases
    assert not segments(final_merge=False).final_merge and segments(final_merge=False).split_creases
    assert not segments(split_creases=False).split_creases and segments(split_creases=False).final_merge
