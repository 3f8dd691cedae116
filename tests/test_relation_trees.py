"""The relation trees: flattened trees predict as scikit-learn does, their checkpoint loads
safely and says what is wrong with a bad one, far pairs are no relation, the layout features
are those of the boxes, and the training path learns the sample scenes."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import CHILD, FATHER, NOREL, Store
from models.checkpoint import CheckpointError
from models.depth_geometry import CLOSEST, DEPTH_GEOMETRY_DIM
from models.relations.trees import (ROW_DIM, TreeEnsemble, TreeRelations, box_layout,
                                    category_onehot, from_sklearn, near_pairs, pair_rows,
                                    row_width)

SAMPLES = Path(__file__).parent.parent / "sample_scenes"


def _fitted(seed: int = 0):
    from sklearn.ensemble import HistGradientBoostingClassifier

    rng = np.random.default_rng(seed)
    X = rng.normal(size=(600, 6))
    y = np.where(X[:, 0] + 0.5 * X[:, 1] > 0.8, FATHER, np.where(X[:, 2] > 0.5, CHILD, NOREL))
    X[rng.random(X.shape) < 0.05] = np.nan  # some missing values: both NaN routes are used
    model = HistGradientBoostingClassifier(max_iter=20, max_leaf_nodes=15, random_state=0)
    return model.fit(X, y), X


def test_flattened_trees_predict_as_scikit_learn():
    model, X = _fitted()
    trees = from_sklearn(model)
    probs = trees.pair_probabilities(X)
    # columns [FATHER, CHILD, NOREL], scikit-learn's in the order of its classes_ (1, 2, 3)
    np.testing.assert_allclose(probs, model.predict_proba(X), atol=1e-12)
    again = TreeEnsemble.from_arrays(trees.to_arrays())
    np.testing.assert_allclose(again.pair_probabilities(X[:50]), probs[:50], atol=0)
    # rows narrower than the features the trees split on are refused, not read out of bounds
    with pytest.raises(ValueError, match="rows of 2 values, the trees read"):
        trees.pair_probabilities(X[:, :2])


def test_bad_tree_arrays_are_refused_with_the_field_named():
    model, _ = _fitted()
    arrays = from_sklearn(model).to_arrays()
    broken = dict(arrays, left=np.full_like(arrays["left"], 10**9))
    with pytest.raises(ValueError, match="outside the forest"):
        TreeEnsemble.from_arrays(broken)
    with pytest.raises(ValueError, match="missing threshold"):
        TreeEnsemble.from_arrays({k: v for k, v in arrays.items() if k != "threshold"})
    with pytest.raises(ValueError, match="one per node"):
        TreeEnsemble.from_arrays(dict(arrays, value=arrays["value"][:-1]))


def test_box_layout_of_two_hand_made_boxes():
    boxes = np.array([[0, 0, 100, 50], [50, 0, 150, 100]], float)
    f = box_layout(boxes, (480, 640))
    assert f.shape == (2, 2, 10)
    np.testing.assert_allclose(f[0, 1, 0], 0.0)  # same width
    np.testing.assert_allclose(f[0, 1, 1], np.log(0.5))  # half as tall
    np.testing.assert_allclose(f[0, 1, 2], -50 / 640)  # centre 50 px to the left
    np.testing.assert_allclose(f[0, 1, 2], -f[1, 0, 2])
    np.testing.assert_allclose(f[0, 1, 6], f[1, 0, 6])  # IoU is symmetric
    np.testing.assert_allclose(f[0, 1, 6], 2500 / (5000 + 10000 - 2500))
    np.testing.assert_allclose([f[0, 1, 7], f[0, 1, 8]], [0.5, 0.25])  # overlap / own area
    assert (f[..., 9] == 2).all()


def test_far_pairs_are_no_relation_without_being_scored():
    model, _ = _fitted()
    trees = from_sklearn(model)
    n = 3
    table = np.zeros((n, n, DEPTH_GEOMETRY_DIM), np.float32)
    table[..., CLOSEST] = 1.0  # all 10 cm or more apart ...
    table[0, 1, CLOSEST] = 0.2  # ... except 0 → 1 (the closer direction counts for both)
    assert near_pairs(table, 1.0).tolist() == [[0, 1], [1, 0]]
    assert len(near_pairs(table, None)) == n * (n - 1)
    boxes = np.array([[0, 0, 10, 10], [5, 5, 20, 20], [100, 100, 120, 130]], float)
    probs = TreeRelations(trees, 1.0).scene_probabilities(table, boxes, (480, 640))
    assert probs.shape == (n, n, 3)
    np.testing.assert_allclose(probs.sum(-1)[~np.eye(n, dtype=bool)], 1.0)
    far = [(0, 2), (2, 0), (1, 2), (2, 1)]
    assert all(tuple(probs[i, j]) == (0.0, 0.0, 1.0) for i, j in far)
    rows, pairs = pair_rows(table, boxes, (480, 640), np.array([[0, 1]]))
    assert rows.shape == (1, ROW_DIM)
    np.testing.assert_allclose(probs[0, 1], trees.pair_probabilities(rows)[0])


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """Trees fitted on the first 12 sample scenes (labelled objects only)."""
    from app.cli import main

    root = tmp_path_factory.mktemp("trees")
    data = root / "scenes"
    keys = sorted(p.name for p in SAMPLES.iterdir() if (p / "scene.json").exists())[:12]
    for k in keys:
        shutil.copytree(SAMPLES / k, data / k)
    out = root / "trees.pt"
    assert main(["train", "relations", "--arch", "trees", "--data", str(data), "--out", str(out),
                 "--objects", "none", "--trees", "40", "--leaves", "15"]) == 0
    return data, out


def test_trees_learn_the_scenes_they_were_fitted_on(trained):
    """Through the pipeline on the labelled boxes: the fitted scenes' trees come back."""
    from models.evaluate import evaluate_relations
    from models.loading import load_relation_trees
    from models.pipeline import Pipeline

    data, out = trained
    trees, config, meta = load_relation_trees(out)
    assert config["arch"] == "trees" and config["max_iter"] == 40 and trees.near_dm == 1.0
    # the trees read the categories of the training labels, one-hot after the geometry
    store = Store(data)
    sample_categories = {o.category for k in store.keys() for o in store.load(k)[1].objects}
    assert trees.vocabulary == tuple(sorted(sample_categories))
    assert config["row_dim"] == row_width(trees.vocabulary) == ROW_DIM + 2 * len(sample_categories)
    assert meta["rows_from"] == "labelled objects" and meta["n_scenes"] == 12
    assert len(trees.trees.roots) == 40 * 3
    pipeline = Pipeline(detector=None, relations=out)
    assert pipeline.relations_name == "trees" and pipeline.feature_model is None
    result = evaluate_relations(Store(data), pipeline, boxes="gt", progress=False)
    assert result.metrics["IA"] >= 0.9, result.metrics["IA"]


def test_bundled_trees_are_the_default_relation_stage():
    from models.loading import DEFAULT_RELATIONS, bundled
    from models.pipeline import Pipeline

    assert DEFAULT_RELATIONS == "trees" and bundled("trees").exists()
    store = Store(SAMPLES)
    scene, labels = store.load(store.keys()[0])
    pred = Pipeline(detector=None).predict(scene, labels)
    n = len(labels.objects)
    assert pred.pair_probs.shape == (n, n, 3) and "relations" in pred.timings_ms
    assert len(pred.order) == n


def test_corrupt_trees_checkpoint_names_the_file(tmp_path, trained, capsys):
    from app.cli import main
    from models.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
    from models.loading import load_relation_trees

    _, out = trained
    ckpt = load_checkpoint(out)
    state = dict(ckpt.state_dict)
    state["right"] = torch.full_like(state["right"], 10**9)
    bad = tmp_path / "bad.pt"
    save_checkpoint(bad, Checkpoint(ckpt.kind, ckpt.config, state, ckpt.metadata), half=False)
    with pytest.raises(CheckpointError, match=f"{bad}: trees: a node index"):
        load_relation_trees(bad)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_relation_trees(garbage)
    # the trees learn from masks: box detections are refused with a message, not a traceback
    assert main(["train", "relations", "--arch", "trees", "--data", str(tmp_path),
                 "--out", str(tmp_path / "x.pt"), "--objects", "detector"]) == 2
    assert "the trees learn from masks" in capsys.readouterr().err


def test_segment_rows_add_the_masks_the_pipeline_gives(trained):
    """With the bundled segments, each scene adds rows of its matched depth segments."""
    from models.loading import (bundled, load_named_join_gate, load_named_merge_net,
                                load_object_model)
    from models.train_trees import scene_rows

    data, _ = trained
    store = Store(data)
    key = store.keys()[0]
    from models.train_trees import PairRows

    gt = PairRows.concat(scene_rows(store, key, 1.0))
    classifier, _ = load_object_model(bundled("classifier"))
    parts = scene_rows(store, key, 1.0, (classifier, load_named_merge_net("bundled"),
                                         load_named_join_gate("bundled")))
    assert len(parts) == 2  # the labelled objects, then the matched segments
    seg = PairRows.concat(parts)
    assert set(seg.group.tolist()) == {0, 1} and (seg.size[seg.group == 0] == len(
        store.load(key)[1].objects)).all()
    rows, labels = seg.rows, seg.targets
    assert len(rows) > len(gt.rows) and rows.shape[1] == ROW_DIM
    np.testing.assert_allclose(rows[:len(gt.rows)], gt.rows)
    assert set(labels.tolist()) <= {FATHER, CHILD, NOREL}
    # each row names its pair's two categories: the labels', then the classifier's
    scene_categories = {o.category for o in store.load(key)[1].objects}
    assert seg.categories.shape == (len(rows), 2)
    assert set(gt.categories.reshape(-1)) <= scene_categories
    assert set(seg.categories.reshape(-1)) <= set(classifier.config.categories)
    # the converse of a segment pair's label is the label of the converse pair
    assert (labels == FATHER).sum() == (labels == CHILD).sum()


def test_trees_fitted_on_gated_segments_name_the_gate(trained, tmp_path, capsys):
    """``--join-gate``: the segments' rows are cut with step 5's gate, as the pipeline cuts
    them, and the checkpoint says which; a file that is not a gate is refused by name."""
    from app.cli import main
    from models.loading import bundled, load_relation_trees

    data, _ = trained
    out = tmp_path / "gated.pt"
    assert main(["train", "relations", "--arch", "trees", "--data", str(data), "--out", str(out),
                 "--objects", "bundled", "--join-gate", "bundled", "--trees", "5",
                 "--leaves", "7"]) == 0
    _, _, meta = load_relation_trees(out)
    assert meta["rows_from"] == "labelled objects and depth segments"
    assert meta["join_gate"] == "bundled"
    wrong = bundled("merge")
    assert main(["train", "relations", "--arch", "trees", "--data", str(data), "--out",
                 str(tmp_path / "no.pt"), "--objects", "bundled", "--join-gate", str(wrong),
                 "--trees", "5"]) == 2
    assert str(wrong) in capsys.readouterr().err and not (tmp_path / "no.pt").exists()


def test_a_pairs_reading_in_centimetres():
    from models.pair_evidence import describe_pair

    d = np.zeros(DEPTH_GEOMETRY_DIM, np.float32)
    d[CLOSEST], d[14], d[13], d[6], d[8], d[9], d[10], d[11], d[15] = \
        0.02, 0.03, 0.5, 0.01, 0.8, 0.3, 1.0, 0.6, 1
    c = np.zeros(DEPTH_GEOMETRY_DIM, np.float32)
    c[CLOSEST], c[14], c[6] = 0.02, 0.9, -0.9
    lines = describe_pair(d, c, "cup", "book")
    assert lines[0] == "closest points 0.2 cm apart"
    assert lines[1] == "cup's underside comes within 0.3 cm of book, book's within 9.0 cm of cup"
    assert lines[2] == "where they come closest cup is 5.0 cm higher than book"
    assert lines[3] == ("cup's lowest point is 0.1 cm above book's top, "
                        "book's lowest 9.0 cm below cup's top")
    assert "80% of cup's, 30% of book's" in lines[4] and "+6.0 cm" in lines[4]
    assert lines[-1] == "points from the objects' masks"
    far = d.copy()
    far[CLOSEST], far[8], far[9] = 1.0, 0, 0
    lines = describe_pair(far, c, "cup", "book")
    assert "too far to touch" in lines[0] and "do not overlap" in lines[2]


def test_each_objects_context_among_the_others():
    from models.relations.trees import object_context

    n = 3
    table = np.ones((n, n, DEPTH_GEOMETRY_DIM), np.float32)
    table[0, 1, 14] = 0.01  # 0's underside touches 1 ...
    table[0, 2, 14] = 0.3  # ... and comes 3 cm from 2
    table[2, 1, 14] = 0.02  # 2's underside touches 1
    ctx = object_context(table, np.array([[0, 1], [0, 2], [1, 0]]))
    # (0, 1): 0's underside nearest another object (2): 0.3; 1's underside nearest one but 0: far
    np.testing.assert_allclose(ctx[0], [0.3, 1.0, 1, 0])
    np.testing.assert_allclose(ctx[1], [0.01, 0.02, 1, 1])  # (0, 2): 0 touches 1, 2 touches 1
    np.testing.assert_allclose(ctx[2], [1.0, 0.3, 0, 1])
    two = object_context(table[:2, :2], np.array([[0, 1]]))
    np.testing.assert_allclose(two[0], [1.0, 1.0, 1, 0])  # no third object: far


def test_trees_for_other_rows_are_refused(tmp_path, trained):
    from models.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
    from models.loading import load_relation_trees

    _, out = trained
    ckpt = load_checkpoint(out)
    old = tmp_path / "old.pt"
    save_checkpoint(old, Checkpoint(ckpt.kind, dict(ckpt.config, row_dim=42), ckpt.state_dict,
                                    ckpt.metadata), half=False)
    width = row_width(ckpt.config["categories"])
    with pytest.raises(CheckpointError, match=f"{old}: config: row_dim: expected trees on {width}"):
        load_relation_trees(old)
    # fewer categories than the trees were fitted with: their columns would not line up
    fewer = tmp_path / "fewer.pt"
    save_checkpoint(fewer, Checkpoint(ckpt.kind, dict(ckpt.config, categories=ckpt.config["categories"][:-1]),
                                      ckpt.state_dict, ckpt.metadata), half=False)
    with pytest.raises(CheckpointError, match=f"{fewer}: config: row_dim"):
        load_relation_trees(fewer)
    bad = tmp_path / "bad.pt"
    save_checkpoint(bad, Checkpoint(ckpt.kind, dict(ckpt.config, categories="box"), ckpt.state_dict,
                                    ckpt.metadata), half=False)
    with pytest.raises(CheckpointError, match=f"{bad}: config: categories: expected a list"):
        load_relation_trees(bad)


def test_geometry_only_trees_still_load(tmp_path, trained):
    """``--no-categories`` (and checkpoints from before the categories): rows of geometry."""
    from app.cli import main
    from models.loading import load_relation_trees

    data, _ = trained
    out = tmp_path / "geometry.pt"
    assert main(["train", "relations", "--arch", "trees", "--data", str(data), "--out", str(out),
                 "--objects", "none", "--trees", "5", "--leaves", "7", "--no-categories"]) == 0
    trees, config, _ = load_relation_trees(out)
    assert trees.vocabulary == () and config["row_dim"] == ROW_DIM


def test_categories_end_each_row_one_hot():
    table = np.zeros((3, 3, DEPTH_GEOMETRY_DIM), np.float32)
    boxes = np.array([[0, 0, 10, 10], [5, 5, 20, 20], [30, 30, 40, 40]], float)
    vocabulary = ("ball", "box", "tray")
    np.testing.assert_array_equal(category_onehot(["tray", "mug"], vocabulary),
                                  [[0, 0, 1], [0, 0, 0]])  # an unknown category: all zeros
    rows, pairs = pair_rows(table, boxes, (480, 640), np.array([[0, 1], [2, 0]]),
                            ["box", "tray", "ball"], vocabulary)
    assert rows.shape == (2, ROW_DIM + 6)
    np.testing.assert_array_equal(rows[:, ROW_DIM:], [[0, 1, 0, 0, 0, 1], [1, 0, 0, 0, 1, 0]])
    plain, _ = pair_rows(table, boxes, (480, 640), np.array([[0, 1], [2, 0]]))
    np.testing.assert_array_equal(rows[:, :ROW_DIM], plain)
    unknown, _ = pair_rows(table, boxes, (480, 640), np.array([[0, 1]]), None, vocabulary)
    assert unknown.shape == (1, ROW_DIM + 6) and not unknown[:, ROW_DIM:].any()


def test_pair_evidence_of_a_prediction_on_labelled_boxes():
    from models.pair_evidence import pair_evidence, relation_phrase
    from models.pipeline import Pipeline

    store = Store(SAMPLES)
    scene, labels = store.load(store.keys()[0])
    pred = Pipeline(detector=None).predict(scene, labels)
    instances = [o.instance for o in labels.objects]
    ev = pair_evidence(scene, pred, 0, 1, ("a", "b"), instances)
    assert ev.probability == pytest.approx(pred.pair_probs[0, 1].max())
    assert ev.relation == (FATHER, CHILD, NOREL)[int(np.argmax(pred.pair_probs[0, 1]))]
    x1, y1, x2, y2 = ev.union_box
    for k in (0, 1):
        bx = pred.boxes[k]
        assert x1 <= bx[0] and y1 <= bx[1] and x2 >= bx[2] and y2 >= bx[3]
    assert ev.lines[-1] == "points from the objects' masks"
    read = pair_evidence(scene, pred, 0, 1, ("a", "b"), instances, read_categories=True)
    assert read.lines[:-1] == ev.lines
    assert read.lines[-1] == (f"categories read: a as {labels.objects[0].category}, "
                              f"b as {labels.objects[1].category}")
    assert relation_phrase(CHILD, "cup", "book") == "cup rests on book"
    assert relation_phrase(FATHER, "book", "cup") == "cup rests on book"
    with pytest.raises(ValueError, match="two different objects"):
        pair_evidence(scene, pred, 0, 0, ("a", "a"))


def test_scene_context_reads_the_first_pass_for_the_other_objects():
    from models.relations.trees import SCENE_CONTEXT_DIM, scene_context, scene_table

    # three objects: 0 rests on 1 (0.8) and on 2 (0.6); nothing else
    pairs = np.array([[0, 1], [1, 0], [0, 2], [2, 0], [1, 2]])
    first = np.array([[0.0, 0.8, 0.2], [0.8, 0.0, 0.2], [0.0, 0.6, 0.4], [0.6, 0.0, 0.4],
                      [0.0, 0.0, 1.0]])  # [FATHER, CHILD, NOREL]; (1, 0) is its converse
    table = scene_table(3, pairs, first)
    np.testing.assert_array_equal(table[2, 1], [0, 0, 1])  # an unscored pair: no relation
    ctx = scene_context(table, pairs)
    assert ctx.shape == (5, SCENE_CONTEXT_DIM)
    # (0, 1): its own answer; 0 also rests on 2 (0.6) and holds nothing; 1 rests on nothing
    # but the pair and holds up no third object
    np.testing.assert_allclose(ctx[0], [0.0, 0.8, 0.2, 0.6, 0.6, 0.0, 0.0, 0.0, 0.0])
    # (1, 2): 1 holds up 0 (0.8), 2 holds up 0 (0.6)
    np.testing.assert_allclose(ctx[4], [0.0, 0.0, 1.0, 0.0, 0.0, 0.8, 0.0, 0.0, 0.6])
    assert scene_context(table, np.zeros((0, 2), np.int64)).shape == (0, SCENE_CONTEXT_DIM)


def test_second_pass_trees_train_load_and_learn_the_scenes(trained, tmp_path):
    from app.cli import main
    from models.evaluate import evaluate_relations
    from models.loading import load_relation_trees
    from models.pipeline import Pipeline

    data, _ = trained
    out = tmp_path / "trees2.pt"
    assert main(["train", "relations", "--arch", "trees", "--data", str(data), "--out", str(out),
                 "--objects", "none", "--trees", "40", "--leaves", "15", "--second-rounds", "20"]) == 0
    trees, config, meta = load_relation_trees(out)
    assert config["second_pass"] is True and trees.second is not None
    assert len(trees.second.roots) == 20 * 3 and len(trees.trees.roots) == 40 * 3
    assert trees.second.values_read > config["row_dim"]  # it reads the scene context
    assert meta["second_pass_loss_out_of_fold"] > 0
    result = evaluate_relations(Store(data), Pipeline(detector=None, relations=out), boxes="gt",
                                progress=False)
    assert result.metrics["IA"] >= 0.9, result.metrics["IA"]
    # a first-pass-only checkpoint has no second pass
    assert load_relation_trees(trained[1])[0].second is None
