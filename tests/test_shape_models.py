"""The 3D nets (BNSC completion, OGAG areas), their training/evaluation and the shape stage."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Store
from annotator.voxel_grid import surface_voxels
from models.checkpoint import CheckpointError
from models.pipeline import Pipeline
from models.shape_nets import (BNSC, SameConv3d, ShapeNetConfig, build_shape_net,
                               positive_weighted_bce)
from models.shape_stage import ShapeStage, load_shape_net
from models.shape_train import (ShapeExamples, area_scores, calibrate_checkpoint,
                                choose_area_threshold, evaluate_areas, evaluate_completion,
                                jaccard, train_shape_net)

TINY = (4, 8)
torch.set_num_threads(1)  # the nets are tiny; more threads only contend on a busy machine


def box_example(lo, hi, n=40) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A solid box, its camera-facing (low z) face as the partial view, one side as contacts."""
    full = np.zeros((n,) * 3, bool)
    full[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    partial = np.zeros_like(full)
    partial[lo[0]:hi[0], lo[1]:hi[1], lo[2]] = True
    contacts = np.zeros_like(full)
    contacts[lo[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    contacts[hi[0] - 1, lo[1]:hi[1], lo[2]:hi[2]] = True
    return partial, full, contacts


@pytest.fixture(scope="module")
def examples() -> ShapeExamples:
    rows = [box_example((8, 10, 12), (32, 30, 26)), box_example((14, 6, 14), (26, 34, 30))]
    p, f, c = (np.stack(x) for x in zip(*rows))
    return ShapeExamples(p, f, c, ["train", "test"], ["s0", "s1"], [1, 1], ["a", "b"])


def test_nets_keep_the_40_grid():
    x = torch.zeros(2, 1, 40, 40, 40)
    for kind in ("completion", "areas"):
        net = build_shape_net(ShapeNetConfig(kind=kind, widths=TINY)).eval()
        assert net(x).shape == (2, 1, 40, 40, 40)
    block = BNSC(3, 8)
    assert block(torch.zeros(1, 3, 10, 10, 10)).shape == (1, 8, 10, 10, 10)
    with pytest.raises(ValueError, match="unknown shape network"):
        build_shape_net(ShapeNetConfig(kind="teapot"))


@pytest.mark.parametrize("kernel", [1, 3, 4])
def test_same_conv_pads_as_torch_same_padding_without_its_warning(kernel):
    torch.manual_seed(0)
    reference = torch.nn.Conv3d(2, 3, kernel, padding="same")
    conv = SameConv3d(2, 3, kernel)
    conv.load_state_dict(reference.state_dict())  # same parameters, same keys
    x = torch.randn(1, 2, 7, 8, 9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch warns here for the even kernel
        expected = reference(x)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = conv(x)
    assert got.shape == x.shape[:1] + (3,) + x.shape[2:]
    assert torch.equal(got, expected)


def test_positive_weight_raises_the_loss_of_missed_positives():
    logits = torch.full((1, 1, 2, 2, 2), -2.0)
    target = torch.ones_like(logits)
    assert positive_weighted_bce(logits, target, 5.0) > 4 * positive_weighted_bce(logits, target, 1.0)


@pytest.mark.parametrize("kind", ["completion", "areas"])
def test_each_net_overfits_a_tiny_set(kind):
    # the nets are fully convolutional: a 16³ grid fits the same way as 40³, 15× faster
    torch.manual_seed(0)
    net = build_shape_net(ShapeNetConfig(kind=kind, widths=TINY))
    rows = [box_example((3, 4, 5), (13, 12, 11), 16), box_example((5, 2, 6), (11, 14, 13), 16)]
    p, f, c = (np.stack(x) for x in zip(*rows))
    x_np, y_np = (p, f) if kind == "completion" else (f, c)
    x = torch.from_numpy(x_np.astype(np.float32))[:, None]
    y = torch.from_numpy(y_np.astype(np.float32))[:, None]
    opt = torch.optim.Adam(net.parameters(), lr=2e-2)
    score = 0.0
    for step in range(200):
        net.train()
        loss = positive_weighted_bce(net(x), y, 2.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 5 == 4:
            net.eval()
            with torch.no_grad():
                pred = torch.sigmoid(net(x))[:, 0].numpy() > 0.5
            score = np.mean([jaccard(p, t) for p, t in zip(pred, y_np)])
            if score > 0.9:
                break
    assert score > 0.9, f"{kind} reached IoU {score:.2f} only"


def test_train_save_load_and_evaluate(examples, tmp_path: Path):
    out = tmp_path / "completion.pt"
    report = train_shape_net(examples, "completion", out, epochs=1, widths=TINY, batch_size=2)
    assert report.epochs == 1 and out.exists()
    net, config, meta = load_shape_net(out, "completion")
    assert config.widths == TINY and meta["n_examples"] == 2
    metrics = evaluate_completion(net, examples)
    assert set(metrics["iou_by_split"]) == {"train", "test"} and metrics["n"] == 2
    assert set(metrics["iou_by_category"]) == {"a", "b"}  # the variants' names before a "-"
    assert 0.0 <= metrics["iou"] <= 1.0
    with pytest.raises(CheckpointError, match="expected a areas network"):
        load_shape_net(out, "areas")
    areas_out = tmp_path / "areas.pt"
    train_shape_net(examples, "areas", areas_out, epochs=1, widths=TINY, batch_size=2)
    m = evaluate_areas(load_shape_net(areas_out, "areas")[0], examples)
    assert m["n"] == 2 and set(m) >= {"iou", "precision", "recall", "ms_per_object"}


def test_areas_need_contacts(examples, tmp_path: Path):
    empty = ShapeExamples(examples.partial, examples.full, np.zeros_like(examples.contacts),
                          examples.split, examples.scene, examples.object_id, examples.variant)
    with pytest.raises(ValueError, match="label grasps first"):
        train_shape_net(empty, "areas", tmp_path / "a.pt", epochs=1, widths=TINY)


def test_area_scores_count_surface_voxels_only():
    _, full, contacts = box_example((10, 10, 10), (20, 20, 20))
    prob = np.zeros(full.shape, np.float32)
    prob[10, 10:20, 10:20] = 1.0  # one of the two contact sides
    prob[15, 15, 15] = 1.0  # an interior voxel: not on the surface, not counted
    tp, fp, fn = area_scores(prob, full, contacts)
    assert (tp, fp, fn) == (100, 0, 100)
    assert surface_voxels(full)[contacts].all()


class FixedAreas(torch.nn.Module):
    """Contact probability 0.32 on the examples' contact voxels, 0.08 elsewhere."""

    def __init__(self, contacts: np.ndarray) -> None:
        super().__init__()
        self.contacts = [torch.from_numpy(c) for c in contacts]
        self.config = ShapeNetConfig(kind="areas", widths=TINY)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # the examples' shapes differ: find which one this input is
        k = next(i for i, c in enumerate(self.contacts) if bool((x[0, 0] > 0.5)[c].all()))
        p = torch.where(self.contacts[k], 0.32, 0.08)[None, None]
        return torch.log(p / (1 - p))


def test_threshold_is_chosen_where_the_iou_is_highest(examples):
    net = FixedAreas(examples.contacts)
    assert evaluate_areas(net, examples)["iou"] == 0.0  # nothing above the default 0.5
    threshold, curve = choose_area_threshold(net, examples)
    assert 0.08 < threshold < 0.32
    assert max(row["iou"] for row in curve) == 1.0
    assert evaluate_areas(net, examples, threshold=threshold)["iou"] == 1.0


def test_calibrated_threshold_is_stored_and_used(examples, tmp_path: Path):
    out = tmp_path / "areas.pt"
    train_shape_net(examples, "areas", out, epochs=1, widths=TINY, batch_size=2, pos_weight=5.0)
    row = calibrate_checkpoint(out, "areas", examples, "val-dir")
    net, config, meta = load_shape_net(out, "areas")
    assert config.threshold == row["threshold"] and meta["pos_weight"] == 5.0
    assert meta["threshold_choice"]["data"] == "val-dir" and len(meta["threshold_choice"]["curve"])
    assert evaluate_areas(net, examples)["threshold"] == config.threshold


def test_examples_round_trip(examples, tmp_path: Path):
    examples.save(tmp_path / "ex.npz")
    back = ShapeExamples.load(tmp_path / "ex.npz")
    np.testing.assert_array_equal(back.full, examples.full)
    assert back.split == examples.split and back.object_id == examples.object_id


@pytest.fixture(scope="module")
def stage_checkpoints(tmp_path_factory, examples) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("ckpt")
    paths = folder / "completion.pt", folder / "areas.pt"
    for kind, path in zip(("completion", "areas"), paths):
        train_shape_net(examples, kind, path, epochs=1, widths=TINY, batch_size=2)
    return paths


@pytest.mark.parametrize("points, message", [
    (np.zeros((0, 3)), "0 finite depth point"),  # empty mask
    (np.array([[0.1, 0.0, 0.02]]), "1 finite depth point"),  # one-pixel mask
    (np.full((200, 3), np.nan), "0 finite depth point"),  # NaN depth
])
def test_stage_reports_degenerate_objects(stage_checkpoints, points, message):
    stage = ShapeStage.from_checkpoints(*stage_checkpoints)
    shape = stage.run(7, points, np.eye(4))
    assert shape.error and message in shape.error and shape.completed is None
    assert shape.to_dict()["error"] == shape.error


def test_pipeline_returns_shapes_per_object(stage_checkpoints, box_scene: Path):
    scene, labels = Store(box_scene.parent).load("box-scene")
    pipe = Pipeline(detector=None, relations="geometric", shape=stage_checkpoints[0],
                    areas=stage_checkpoints[1])
    pred = pipe.predict(scene, labels)
    assert [s.object_id for s in pred.shapes] == labels.object_ids
    assert "shape" in pred.timings_ms
    for s in pred.shapes:
        assert s.error is None and s.partial.any() and s.axes is not None
        d = s.to_dict()
        assert {"grid", "partial_voxels", "completed_voxels", "grasp_area_voxels", "pca",
                "wrist_angle_deg", "axis_ill_defined", "timings_ms"} <= set(d)
    assert "shapes" in pred.to_dict()


class Ramp(torch.nn.Module):
    """Logit = the input plus a ramp along the grid's first axis: not mirror-symmetric."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ramp = torch.linspace(-2, 2, x.shape[2]).view(1, 1, -1, 1, 1)
        return x + ramp


def test_mirror_averages_the_answer_to_the_flipped_grid():
    from models.shape_stage import predict_logits

    grids = np.zeros((1, 8, 8, 8), np.float32)
    grids[0, 1:3, 2:5, 2:5] = 1.0
    plain = predict_logits(Ramp(), grids)
    mirrored = predict_logits(Ramp(), grids, mirror=True)
    flipped = predict_logits(Ramp(), grids[:, ::-1].copy())[:, ::-1]
    np.testing.assert_allclose(mirrored, (plain + flipped) / 2, atol=1e-6)
    assert not np.allclose(mirrored, plain)
    # an identity net is its own mirror image: the mirror changes nothing
    ident = lambda x: (x - 0.5) * 4  # noqa: E731
    np.testing.assert_allclose(predict_logits(ident, grids, mirror=True), predict_logits(ident, grids),
                               atol=1e-6)


class FixedCompletion(torch.nn.Module):
    """Occupancy 0.7 on the example's true shape, 0.6 on a shell of false voxels around it,
    0.2 elsewhere: the best threshold lies between 0.6 and 0.7."""

    def __init__(self, fulls: np.ndarray) -> None:
        super().__init__()
        from scipy.ndimage import binary_dilation

        self.fulls = [torch.from_numpy(f) for f in fulls]
        self.shells = [torch.from_numpy(binary_dilation(f) & ~f) for f in fulls]
        self.config = ShapeNetConfig(kind="completion", widths=TINY)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k = next(i for i, f in enumerate(self.fulls) if bool(f[x[0, 0] > 0.5].all()))
        p = torch.full(x.shape[2:], 0.2)
        p[self.shells[k]] = 0.6
        p[self.fulls[k]] = 0.7
        return torch.log(p / (1 - p))[None, None]


def test_completion_threshold_is_chosen_where_the_iou_is_highest(examples):
    from models.shape_train import choose_completion_threshold

    net = FixedCompletion(examples.full)
    assert evaluate_completion(net, examples, mirror=False)["iou"] < 1.0  # 0.5 keeps the shell
    threshold, curve = choose_completion_threshold(net, examples, mirror=False)
    assert 0.6 <= threshold < 0.7 and max(row["iou"] for row in curve) == 1.0
    metrics = evaluate_completion(net, examples, mirror=False, threshold=threshold)
    assert metrics["iou"] == 1.0 and metrics["threshold"] == threshold


def test_calibrated_completion_threshold_is_stored_and_used_by_the_stage(examples, tmp_path: Path):
    out = tmp_path / "completion.pt"
    train_shape_net(examples, "completion", out, epochs=1, widths=TINY, batch_size=2)
    row = calibrate_checkpoint(out, "completion", examples, "val-dir")
    net, config, meta = load_shape_net(out, "completion")
    assert config.threshold == row["threshold"] and meta["threshold_choice"]["mirror"] is True
    assert evaluate_completion(net, examples)["threshold"] == config.threshold
    stage = ShapeStage(net)
    points = np.random.default_rng(0).uniform([0, 0, 0], [0.05, 0.05, 0.05], (400, 3))
    shape = stage.run(1, points, np.eye(4))
    assert shape.completion_threshold == config.threshold
    np.testing.assert_array_equal(shape.completed, shape.completed_prob > config.threshold)


# -- the seen-free input channel ---------------------------------------------------------------
def with_free(examples: ShapeExamples) -> ShapeExamples:
    """The examples with a seen-free channel: everything in front of the observed face."""
    free = np.zeros_like(examples.partial)
    for k, p in enumerate(examples.partial):
        first = np.argmax(p.any(axis=(0, 1)))
        free[k, :, :, :first] = True
    return ShapeExamples(examples.partial, examples.full, examples.contacts, examples.split,
                         examples.scene, examples.object_id, examples.variant, free)


def test_widened_net_answers_as_the_one_channel_net_until_trained(examples):
    from models.shape_nets import with_seen_free_input
    from models.shape_stage import predict_logits

    net = build_shape_net(ShapeNetConfig(widths=TINY)).eval()
    wide = with_seen_free_input(net).eval()
    assert wide.config.in_channels == 2 and net.config.in_channels == 1
    ex = with_free(examples)
    np.testing.assert_allclose(predict_logits(wide, ex.completion_input(wide), mirror=True),
                               predict_logits(net, ex.completion_input(net), mirror=True), atol=1e-6)
    with pytest.raises(ValueError, match="one-channel"):
        with_seen_free_input(wide)


def test_seen_free_training_stage_and_cache(examples, stage_checkpoints, box_scene: Path,
                                            tmp_path: Path):
    with pytest.raises(ValueError, match="lack the seen-free voxels"):
        train_shape_net(examples, "completion", tmp_path / "x.pt", epochs=1, seen_free=True,
                        widths=TINY)
    ex = with_free(examples)
    out = tmp_path / "free.pt"
    train_shape_net(ex, "completion", out, epochs=1, batch_size=2, seen_free=True,
                    init=stage_checkpoints[0])
    net, config, _ = load_shape_net(out, "completion")
    assert config.in_channels == 2 and config.widths == TINY
    assert evaluate_completion(net, ex)["n"] == 2
    # the cache keeps the channel; a cache from before has none (and is rebuilt on load)
    ex.save(tmp_path / "ex.npz")
    np.testing.assert_array_equal(ShapeExamples.load(tmp_path / "ex.npz").free, ex.free)
    examples.save(tmp_path / "old.npz")
    assert ShapeExamples.load(tmp_path / "old.npz").free is None
    # the stage needs the depth image for such a net, and says so instead of failing
    stage = ShapeStage(net)
    points = np.random.default_rng(0).uniform([0, 0, 0.4], [0.05, 0.05, 0.45], (400, 3))
    shape = stage.run(1, points, np.eye(4))
    assert shape.error and "depth image" in shape.error
    K = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    shape = stage.run(1, points, np.eye(4), np.ones((64, 64)), K)
    assert shape.error is None and shape.completed_prob.shape == (40, 40, 40)
    # and the pipeline gives it the scene's depth
    scene, labels = Store(box_scene.parent).load("box-scene")
    pred = Pipeline(detector=None, relations="geometric", shape=out, areas=None).predict(scene, labels)
    assert pred.shapes and all(s.error is None for s in pred.shapes)


@pytest.mark.parametrize("kind, in_channels", [("completion", 2), ("areas", 1)])
def test_wider_net_answers_as_the_narrow_one_until_trained(kind, in_channels):
    from models.shape_nets import widen_shape_net

    torch.manual_seed(0)
    net = build_shape_net(ShapeNetConfig(kind=kind, widths=TINY, in_channels=in_channels))
    with torch.no_grad():  # running statistics that are not the initial ones
        for _ in range(2):
            net(torch.rand(2, in_channels, 40, 40, 40))
    net.eval()
    wide = widen_shape_net(net, (8, 12)).eval()
    assert wide.config.widths == (8, 12) and wide.config.kind == kind
    assert sum(p.numel() for p in wide.parameters()) > sum(p.numel() for p in net.parameters())
    x = (torch.rand(2, in_channels, 40, 40, 40) > 0.7).float()
    with torch.no_grad():
        torch.testing.assert_close(wide(x), net(x), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="cannot narrow"):
        widen_shape_net(wide, TINY)


def test_training_widens_the_init_net(examples, stage_checkpoints, tmp_path: Path):
    out = tmp_path / "wide.pt"
    with pytest.raises(ValueError, match="give --init"):
        train_shape_net(examples, "completion", out, epochs=1, widths=TINY, widen=(8, 12))
    train_shape_net(examples, "completion", out, epochs=2, batch_size=2,
                    init=stage_checkpoints[0], widen=(8, 12))
    net, config, _ = load_shape_net(out, "completion")
    assert config.widths == (8, 12)
    # the new channels learned something: the old ones read them through non-zero weights
    assert net.down1.body[0][0].weight[:TINY[0], TINY[0]:].abs().sum() > 0
    assert evaluate_completion(net, examples)["n"] == 2
