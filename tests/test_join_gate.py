"""Step 5's join gate: flat binary forests, the candidates across any nearer surface, the
gate's measurements and veto on analytic scenes, fitting and checkpoints, the pipeline."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Camera
from models.checkpoint import Checkpoint, CheckpointError, save_checkpoint
from models.depth_segments import (SegmentConfig, occluder_join_candidates,
                                   segment_objects, segments_before_join)
from models.flat_forest import FlatForest, forest_from_sklearn
from models.join_gate import (JOIN_FEATURES, JoinGate, candidate_rows, load_join_gate,
                              save_join_gate)
from models.train_join_gate import GateExamples, fit_gate, majority_instance


def _flat_camera(width: int, height: int = 30) -> Camera:
    """Looking straight down from 1 m: depth 1 m is the table, less is above it."""
    K = np.array([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = 1.0
    return Camera(width, height, K, T)


def _slab_behind_two_bars(width: int = 40):
    """A red slab (10 cm high) seen on both sides of two bars standing side by side in front
    of its middle, a blue one and a taller green one: no one segment hides the whole gap."""
    depth = np.ones((30, width))
    rgb = np.zeros((30, width, 3), np.uint8)
    depth[5:25, 5:width - 5] = 0.9
    rgb[5:25, 5:width - 5] = (200, 60, 50)
    mid = width // 2
    depth[1:29, mid - 4:mid] = 0.8
    rgb[1:29, mid - 4:mid] = (40, 60, 200)
    depth[1:29, mid:mid + 4] = 0.75
    rgb[1:29, mid:mid + 4] = (40, 200, 60)
    return rgb, depth


def _constant_gate(p_same: float, threshold: float = 0.5) -> JoinGate:
    """A gate of one leaf: the same chance of one object for every candidate."""
    logit = float(np.log(p_same / (1 - p_same)))
    none = np.zeros(1, np.int64)
    forest = FlatForest(feature=none, threshold=np.zeros(1), left=none, right=none,
                        missing_left=np.zeros(1, bool), leaf=np.ones(1, bool),
                        value=np.zeros(1), roots=none, tree_class=none,
                        baseline=np.array([logit]), depth=0)
    return JoinGate(forest, threshold)


def _separable_examples(seed: int = 0) -> GateExamples:
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(400, len(JOIN_FEATURES)))
    same = rows[:, 7] < 1.0  # "one object" unless the pieces' tops differ a lot
    return GateExamples(rows, same, scenes=40)


def test_a_binary_forest_predicts_as_scikit_learn():
    from sklearn.ensemble import HistGradientBoostingClassifier

    ex = _separable_examples()
    model = HistGradientBoostingClassifier(max_iter=20, random_state=0).fit(ex.rows, ex.same)
    forest = forest_from_sklearn(model)
    p = 1 / (1 + np.exp(-forest.raw_scores(ex.rows)[:, 0]))
    np.testing.assert_allclose(p, model.predict_proba(ex.rows)[:, 1], atol=1e-12)
    again = FlatForest.from_arrays(forest.to_arrays())
    np.testing.assert_array_equal(again.raw_scores(ex.rows[:20]), forest.raw_scores(ex.rows[:20]))
    with pytest.raises(ValueError, match="without a baseline"):
        FlatForest.from_arrays(dict(forest.to_arrays(),
                                    tree_class=np.ones_like(forest.tree_class)))


def test_without_a_gate_the_join_needs_one_occluder_and_with_one_the_gate_decides():
    rgb, depth = _slab_behind_two_bars()
    cam = _flat_camera(40)
    # the rule: the two pieces lie behind different bars, so step 5 leaves them apart
    assert segment_objects(rgb, depth, cam).max() == 4
    # a gate sees the candidate across both bars (all nearer than the slab) and decides
    joined = segment_objects(rgb, depth, cam, join_gate=_constant_gate(0.9))
    assert joined.max() == 3 and joined[15, 8] == joined[15, 32]
    apart = segment_objects(rgb, depth, cam, join_gate=_constant_gate(0.1))
    assert apart.max() == 4 and apart[15, 8] != apart[15, 32]


def test_the_candidate_rows_measure_the_two_pieces():
    rgb, depth = _slab_behind_two_bars()
    cam = _flat_camera(40)
    cfg = SegmentConfig()
    p, labels = segments_before_join(rgb, depth, cam, cfg)
    assert occluder_join_candidates(labels, p.depth, p.rgb, cfg) == []  # no common occluder
    (c,) = occluder_join_candidates(labels, p.depth, p.rgb, cfg, common_front=False)
    assert not c.near and c.chroma < 1e-9 and 8 <= c.gap <= 10
    (row,) = candidate_rows(labels, p, cam, [c])
    f = dict(zip(JOIN_FEATURES, row))
    assert f["top_a_m"] == pytest.approx(0.1, abs=0.005) and f["top_diff_m"] < 1e-6
    # the union of the two pieces spans the slab: 30 px at 50 px per metre at 0.9 m
    assert f["union_long_m"] == pytest.approx(30 * 0.9 / 50, rel=0.1)
    assert f["rgb_l1"] < 1e-9 and f["depth_diff_rel"] < 1e-9


def test_the_gate_fits_saves_and_loads(tmp_path: Path):
    ex = _separable_examples()
    gate = fit_gate(ex, seed=0, rounds=50)
    p = gate.p_same(ex.rows)
    assert ((p >= 0.5) == ex.same).mean() > 0.97  # it learns the training set
    save_join_gate(tmp_path / "gate.pt", gate, {"seed": 0})
    again = load_join_gate(tmp_path / "gate.pt")
    np.testing.assert_array_equal(again.p_same(ex.rows), p)
    assert again.threshold == gate.threshold
    with pytest.raises(ValueError, match="both true and false"):
        fit_gate(GateExamples(ex.rows, np.ones(len(ex.rows), bool), 40))


def test_bad_gate_checkpoints_are_refused_naming_the_file(tmp_path: Path):
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_join_gate(tmp_path / "junk.pt")
    gate = _constant_gate(0.5)
    state = {k: torch.as_tensor(np.asarray(v)) for k, v in gate.forest.to_arrays().items()}
    save_checkpoint(tmp_path / "other.pt", Checkpoint("join-gate", {"features": ["gap_px"]}, state),
                    half=False)
    with pytest.raises(CheckpointError, match="other.pt: config: features"):
        load_join_gate(tmp_path / "other.pt")
    save_checkpoint(tmp_path / "merge.pt", Checkpoint("segment_merge", {}, state), half=False)
    with pytest.raises(CheckpointError, match="kind: expected a join-gate"):
        load_join_gate(tmp_path / "merge.pt")


def test_majority_instance_ignores_the_table():
    instances = np.array([[0, 0, 2], [2, 3, 0]])
    assert majority_instance(instances, instances >= 0) == 2
    assert majority_instance(instances, instances == 0) == 0


def test_the_bundled_gate_is_the_pipelines_and_lets_the_sample_scenes_true_joins_through():
    from models.pipeline import Pipeline
    from models.train_join_gate import collect_examples

    pipe = Pipeline(relations="geometric")
    assert isinstance(pipe.join_gate, JoinGate)
    assert Pipeline(relations="geometric", join_gate=None).join_gate is None
    samples = Path(__file__).resolve().parents[1] / "sample_scenes"
    ex = collect_examples([samples], pipe.classifier.config.segments, pipe.merge_net,
                          progress=False)
    assert len(ex.same) >= 5 and ex.same.all()  # every candidate there is one object …
    assert (pipe.join_gate.p_same(ex.rows) >= pipe.join_gate.threshold).all()  # … and joined
    with pytest.raises(ValueError, match="both true and false"):
        fit_gate(ex)


def test_a_bad_gate_for_the_pipeline_is_a_clear_error(tmp_path: Path):
    from models.pipeline import Pipeline

    (tmp_path / "gate.pt").write_text("{}")
    with pytest.raises(CheckpointError, match="gate.pt"):
        Pipeline(relations="geometric", join_gate=tmp_path / "gate.pt")


def test_scenes_without_an_instance_mask_cannot_label_joins(tmp_path: Path):
    """The joins' labels come from the instance masks: a capture without one is refused
    naming the scene, not a traceback."""
    from annotator import load_scene
    from scene_factory import make_box_scene
    from models.train_join_gate import scene_examples

    folder = make_box_scene(tmp_path, n_objects=3, scene_id="no-mask")
    (folder / "instances.png").unlink()
    scene = load_scene(folder)
    with pytest.raises(ValueError, match="no-mask: images.instances"):
        scene_examples(scene, SegmentConfig(), None)
