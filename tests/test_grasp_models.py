"""Grasp networks: shapes, overfitting a tiny set, edge cases of prediction, resume, CLI."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Store, load_labels, load_scene
from models.grasp_eval import evaluate_grasps
from models.grasp_nets import GraspNetConfig, build_grasp_net, grasp_loss
from models.grasp_predict import GraspPredictor, load_grasp_net
from models.grasp_train import fit_grasp_net, load_grasp_samples, training_pair
from models.hand_fit import HandGeometry
from models.checkpoint import CheckpointError
from tests.grasp_scenes import make_grasp_scene
from tests.scene_factory import default_camera

torch.set_num_threads(1)


@pytest.mark.parametrize("arch,params", [("ggcnn", 62_420), ("grconvnet", 479_156)])
def test_reference_sizes_and_output_shape(arch, params):
    net = build_grasp_net(GraspNetConfig(arch=arch, channels=16, input_size=72))
    assert sum(p.numel() for p in net.parameters()) == params
    x = torch.zeros(2, 1 if arch == "ggcnn" else 4, 72, 72)
    assert net.eval()(x).shape == (2, 4, 72, 72)


def test_unknown_arch_is_refused():
    with pytest.raises(ValueError, match="arch"):
        build_grasp_net(GraspNetConfig(arch="resnet"))


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("grasp-scenes")
    make_grasp_scene(root, 3, "a")
    make_grasp_scene(root, 4, "b", camera=default_camera(eye=(0.5, 0.3, 0.65)))
    return root


@pytest.mark.parametrize("arch,lr", [("ggcnn", 2e-3), ("grconvnet", 3e-3)])
def test_each_network_overfits_a_tiny_set(tiny_set, arch, lr):
    torch.manual_seed(0)
    config = GraspNetConfig(arch=arch, channels=8, input_size=64, dropout=0.0)
    samples = load_grasp_samples(tiny_set, config)
    assert len(samples) == 2
    pairs = [training_pair(s, config, None) for s in samples]
    x = torch.from_numpy(np.stack([p[0] for p in pairs]))
    y = torch.from_numpy(np.stack([p[1] for p in pairs]))
    net = build_grasp_net(config)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    predictor = GraspPredictor(net, config)

    def score() -> dict:
        net.eval()
        return evaluate_grasps(Store(tiny_set), predictor, progress=False, select="network")

    for step in range(600):
        if step % 25 == 0 and step and (m := score())["accuracy_image"] == 1.0 \
                and m["accuracy_object"] >= 6 / 7:
            break
        net.train()
        loss = grasp_loss(net(x), y, arch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    m = score()
    assert m["n"] == 2 and m["n_objects"] == 7
    assert m["accuracy_image"] == 1.0 and m["accuracy_object"] >= 6 / 7, (step, m)
    # the per-category rows split the object score exactly
    rows = m["by_category"].values()
    assert sum(r["n"] for r in rows) == 7
    assert sum(r["correct"] for r in rows) / 7 == pytest.approx(m["accuracy_object"])
    assert all(r["accuracy"] == r["correct"] / r["n"] for r in rows)


def test_training_resumes_to_the_same_weights(tiny_set, tmp_path, capsys):
    config = GraspNetConfig(arch="ggcnn", input_size=48)
    samples = load_grasp_samples(tiny_set, config)
    fit_grasp_net(samples, config, tmp_path / "a.pt", epochs=2, progress=False)
    assert "resuming" not in capsys.readouterr().err
    fit_grasp_net(samples, config, tmp_path / "b.pt", epochs=2, progress=False, limit_minutes=0)
    assert (tmp_path / "b.pt.train-state").exists()
    fit_grasp_net(samples, config, tmp_path / "b.pt", epochs=2, progress=False)
    # a resumed run says so: its state keeps no record of the data it saw
    assert f"resuming from {tmp_path / 'b.pt.train-state'} after epoch 1" in capsys.readouterr().err
    assert not (tmp_path / "b.pt.train-state").exists()
    a, b = load_grasp_net(tmp_path / "a.pt")[0], load_grasp_net(tmp_path / "b.pt")[0]
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k


def test_fine_tuning_starts_from_the_init_weights_and_keeps_its_config(tiny_set, tmp_path):
    from models.grasp_train import train_grasps

    base = tmp_path / "base.pt"
    train_grasps(tiny_set, base, arch="ggcnn", epochs=1, input_size=48, grasp_pixels_only=True)
    # the init's settings win over the arguments; zero epochs leave its weights untouched
    tuned = tmp_path / "tuned.pt"
    train_grasps([tiny_set, tiny_set], tuned, arch="grconvnet", epochs=1, init=base, lr=0.0)
    a, ca, _ = load_grasp_net(base)
    b, cb, meta = load_grasp_net(tuned)
    assert cb == ca and cb.arch == "ggcnn" and cb.grasp_pixels_only
    # an explicit input size is the one setting that may change: larger crops, same weights
    larger = tmp_path / "larger.pt"
    train_grasps(tiny_set, larger, arch="grconvnet", epochs=1, input_size=64, init=base, lr=0.0)
    _, cl, _ = load_grasp_net(larger)
    assert cl.input_size == 64 and cl.arch == "ggcnn" and cl.grasp_pixels_only
    assert meta["n_scenes"] == 4 and meta["init"] == str(base) and meta["lr"] == 0.0
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k  # lr 0: the tuned net is the init


def test_no_grasp_labels_is_a_clear_error(tmp_path):
    from tests.scene_factory import make_box_scene

    make_box_scene(tmp_path)
    with pytest.raises(ValueError, match="no scene has grasp labels"):
        load_grasp_samples(tmp_path, GraspNetConfig())


def _untrained(arch="grconvnet") -> GraspPredictor:
    torch.manual_seed(0)
    config = GraspNetConfig(arch=arch, channels=8, input_size=64)
    return GraspPredictor(build_grasp_net(config), config)


def test_prediction_lifts_grasps_and_assigns_objects(box_scene):
    scene = load_scene(box_scene)
    labels = load_labels(box_scene, scene.camera)
    boxes = np.array([o.bbox for o in labels.objects], float)
    pred = _untrained().predict(scene.rgb(), scene.depth_m(), scene.camera, boxes, labels.object_ids,
                                scene.instances(), [o.instance for o in labels.objects])
    assert set(pred.per_object) == set(labels.object_ids)
    for oid, grasps in pred.per_object.items():
        assert grasps, f"object {oid} has no grasp"
        g = grasps[0]
        assert g.object_id == oid and g.pose is not None
        assert 0 < g.pose.position[2] < 0.3  # on the boxes, above the table
    assert pred.top1 is not None and "grasps" in pred.timings_ms
    json.dumps(pred.to_dict())
    assert all(g.fit is None for gs in pred.per_object.values() for g in gs)  # not asked for


def test_prediction_fits_each_lifted_grasp_to_the_hand(box_scene):
    scene = load_scene(box_scene)
    labels = load_labels(box_scene, scene.camera)
    boxes = np.array([o.bbox for o in labels.objects], float)
    pred = _untrained().predict(scene.rgb(), scene.depth_m(), scene.camera, boxes, labels.object_ids,
                                scene.instances(), [o.instance for o in labels.objects],
                                hand=HandGeometry())
    for oid, grasps in pred.per_object.items():
        for g in grasps:
            assert g.fit is not None and g.fit.reason
            assert json.loads(json.dumps(g.to_dict()))["hand_fit"]["fits"] == g.fit.fits
        best = pred.fitted_of(oid)
        assert best is None or (best.fit.fits and best in grasps)
        if best is not None:  # the pads close on this object, above the table
            assert 0 < best.fit.centre[2] < best.pose.position[2] + 1e-9


def _grasp(quality: float, object_id: int, fits: bool | None) -> "PredictedGrasp":
    from annotator import Grasp
    from models.grasp_predict import PredictedGrasp
    from models.hand_fit import HandFit

    fit = None if fits is None else HandFit(fits, "fits" if fits else "too wide")
    return PredictedGrasp(Grasp(10.0 * object_id, 5.0, 20.0, 8.0, 0.0), quality, object_id, fit=fit)


def test_the_fitted_top1_is_the_best_grasp_the_hand_fits():
    from models.grasp_eval import image_top1, object_top1
    from models.grasp_predict import GraspPrediction

    wide, fits, fits_too = _grasp(0.9, 1, False), _grasp(0.5, 2, True), _grasp(0.4, 2, True)
    low = _grasp(0.6, 3, False)
    pred = GraspPrediction([wide, low, fits, fits_too], {1: [wide], 2: [fits, fits_too], 3: [low]},
                           window=None, maps=None)
    assert pred.top1 is wide and pred.top1_fitted is fits
    assert image_top1(pred, "network") is wide and image_top1(pred, "fitted") is fits
    assert object_top1(pred, 2, "fitted") is fits
    # an object nothing fits keeps the network's top-1
    assert object_top1(pred, 1, "fitted") is wide and object_top1(pred, 1, "network") is wide
    unfitted = GraspPrediction([wide], {1: [wide]}, window=None, maps=None)
    assert unfitted.top1_fitted is None and image_top1(unfitted, "fitted") is wide
    empty = GraspPrediction([], {1: []}, window=None, maps=None)
    assert image_top1(empty, "fitted") is None and object_top1(empty, 1, "fitted") is None


def test_an_ensemble_of_named_networks(tiny_set, tmp_path, capsys):
    """"A+B" is the ensemble of those networks: with the bundled checkpoints it is the bundled
    ensemble exactly; a missing member is named."""
    from app.cli import main
    from models.grasp_predict import GraspEnsemble, bundled_grasp_net

    named = GraspPredictor.load(f"{bundled_grasp_net('grconvnet')}+ggcnn")
    assert isinstance(named, GraspEnsemble) and named.name == "grconvnet+ggcnn"
    store = Store(tiny_set)
    a = evaluate_grasps(store, named, progress=False)
    b = evaluate_grasps(store, GraspPredictor.load("ensemble"), progress=False)
    for key in ("accuracy_image", "accuracy_object", "by_category", "views"):
        assert a[key] == b[key], key
    capsys.readouterr()
    missing = tmp_path / "missing.pt"
    assert main(["eval", "grasps", "--data", str(tiny_set), "--model", f"{missing}+ggcnn"]) == 1
    assert f"{missing}: no such checkpoint file" in capsys.readouterr().err
    with pytest.raises(CheckpointError, match="members are checkpoints"):
        GraspPredictor.load("ggcnn+ensemble")
    assert main(["eval", "grasps", "--data", str(tiny_set), "--model", "ggcnn+ensemble"]) == 1
    err = capsys.readouterr().err
    assert "members are checkpoints" in err and "Traceback" not in err


def test_eval_grasps_scores_the_chosen_top1(tiny_set):
    store = Store(tiny_set)
    net = _untrained()
    with pytest.raises(ValueError, match="select"):
        evaluate_grasps(store, net, progress=False, select="best")
    network = evaluate_grasps(store, net, progress=False, select="network")
    fitted = evaluate_grasps(store, net, progress=False)
    assert network["select"] == "network" and fitted["select"] == "fitted"
    assert network["n_objects"] == fitted["n_objects"] == 7


def test_edge_cases_give_results_not_crashes(box_scene):
    scene = load_scene(box_scene)
    camera = scene.camera
    H, W = camera.height, camera.width
    p = _untrained("ggcnn")
    # no objects at all: the image top-1 still exists, nothing per object
    pred = p.predict(None, scene.depth_m(), camera, np.zeros((0, 4)), [])
    assert pred.per_object == {} and pred.top1 is not None
    # an empty mask and a one-pixel mask
    inst = np.zeros((H, W), np.uint16)
    inst[200, 300] = 2
    pred = p.predict(None, scene.depth_m(), camera, np.array([[0, 0, 1, 1], [300, 200, 301, 201]], float),
                     [1, 2], inst, [1, 2])
    assert pred.per_object[1] == []
    assert len(pred.per_object[2]) == 1
    # NaN and zero depth everywhere: grasps in 2D, each with a clear lift error
    for bad in (np.full((H, W), np.nan, np.float32), np.zeros((H, W), np.float32)):
        pred = p.predict(None, bad, camera, np.array([[250, 150, 350, 250]], float), [1])
        g = pred.per_object[1][0]
        assert g.pose is None and "no depth reading" in g.lift_error
    # an object cut by the image border
    pred = p.predict(None, scene.depth_m(), camera, np.array([[0, 100, 40, 220]], float), [7])
    g = pred.per_object[7][0]
    assert 0 <= g.rect.cx < 40 and g.object_id == 7


def test_a_checkpoint_of_another_kind_is_refused(tmp_path):
    from models.loading import bundled

    if not bundled("detector").exists():
        pytest.skip("no bundled detector")
    with pytest.raises(CheckpointError, match="grasps"):
        load_grasp_net(bundled("detector"))


def test_cli_train_and_eval_grasps(tiny_set, tmp_path, capsys):
    from app.cli import main

    out = tmp_path / "g.pt"
    assert main(["train", "grasps", "--data", str(tiny_set), "--out", str(out), "--arch", "ggcnn",
                 "--epochs", "1", "--input-size", "48"]) == 0
    js = tmp_path / "eval.json"
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:  # --threads is applied (it was ignored before the sixteenth session)
        assert main(["eval", "grasps", "--data", str(tiny_set), "--model", str(out), "--json",
                     str(js), "--threads", "1"]) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)
    metrics = json.loads(js.read_text())
    for key in ("accuracy_image", "accuracy_object", "n", "ms_per_image"):
        assert key in metrics
    assert metrics["n"] == 2
    assert sum(r["n"] for r in metrics["by_category"].values()) == metrics["n_objects"]
    out_text = capsys.readouterr().out
    assert "accuracy" in out_text and "per object by category: " in out_text


def test_pipeline_grasp_stage(box_scene, tmp_path):
    from annotator import load_labels, load_scene
    from models.checkpoint import Checkpoint, save_checkpoint
    from models.pipeline import Pipeline

    p = _untrained()
    path = tmp_path / "g.pt"
    save_checkpoint(path, Checkpoint("grasps", p.config.to_dict(), p.model.state_dict()))
    scene = load_scene(box_scene)
    labels = load_labels(box_scene, scene.camera)
    pred = Pipeline(detector=None, relations="geometric", grasps=path).predict(scene, labels)
    assert set(pred.grasps) == set(labels.object_ids) and "grasps" in pred.timings_ms
    top = pred.grasps[labels.object_ids[0]][0]
    assert top.object_id == labels.object_ids[0] and top.pose is not None
    d = json.loads(json.dumps(pred.to_dict()))
    assert set(d["grasps"]) == {str(i) for i in labels.object_ids}
    assert len(d["grasps"][str(top.object_id)][0]["pose"]["position"]) == 3
    assert "grasps" not in Pipeline(detector=None, relations="geometric").predict(scene, labels).to_dict()


def test_cli_predict_returns_grasps_per_object(box_scene, tmp_path, capsys):
    from app.cli import main
    from models.checkpoint import Checkpoint, save_checkpoint

    p = _untrained("ggcnn")
    path = tmp_path / "g.pt"
    save_checkpoint(path, Checkpoint("grasps", p.config.to_dict(), p.model.state_dict()))
    out = tmp_path / "pred.json"
    assert main(["predict", str(box_scene), "--boxes", "gt", "--geometric", "--grasps", str(path),
                 "--json", str(out)]) == 0
    pred = json.loads(out.read_text())
    assert set(pred["grasps"]) == {str(o["id"]) for o in pred["objects"]}
    assert all("hand_fit" in gs[0] for gs in pred["grasps"].values() if gs and gs[0]["pose"])
    text = capsys.readouterr().out
    assert "grasp " in text and ("fitted to the hand" in text or "the hand does not fit" in text)


def test_bundled_nets_load_with_their_test_time_views(box_scene):
    from models.grasp_predict import DEFAULT_VIEWS

    assert GraspPredictor.load("grconvnet").views == DEFAULT_VIEWS["grconvnet"] == 4
    assert GraspPredictor.load("ggcnn").views == DEFAULT_VIEWS["ggcnn"] == 2
    assert GraspPredictor.load("ggcnn", views=1).views == 1
    # the views average the maps: same shapes, a grasp for every object, other values
    scene = load_scene(box_scene)
    labels = load_labels(box_scene, scene.camera)
    boxes = np.array([o.bbox for o in labels.objects], float)
    plain, turned = _untrained(), _untrained()
    turned.views = 8
    args = (scene.rgb(), scene.depth_m(), scene.camera, boxes, labels.object_ids)
    a, b = plain.predict(*args, lift=False), turned.predict(*args, lift=False)
    assert a.maps.quality.shape == b.maps.quality.shape
    assert all(b.per_object[oid] for oid in labels.object_ids)
    assert not np.allclose(a.maps.quality, b.maps.quality)


def test_ensemble_averages_its_networks_maps(box_scene):
    from models.grasp_input import scene_crop
    from models.grasp_predict import GraspEnsemble

    scene = load_scene(box_scene)
    labels = load_labels(box_scene, scene.camera)
    boxes = np.array([o.bbox for o in labels.objects], float)
    rgbd, depth = _untrained("grconvnet"), _untrained("ggcnn")
    depth.views = 2
    args = (scene.rgb(), scene.depth_m(), scene.camera)
    window = scene_crop(boxes, scene.depth_m().shape, 64)
    pair = GraspEnsemble([depth, rgbd])
    np.testing.assert_allclose(pair.raw_output(*args, window),
                               (rgbd.raw_output(*args, window) + depth.raw_output(*args, window)) / 2,
                               atol=1e-6)
    assert pair.reads_rgb and not depth.reads_rgb  # one member reads colour: the ensemble does
    assert pair.name == "ggcnn+grconvnet" and pair.views == [2, 1]
    # one member alone answers as that network
    alone = GraspEnsemble([rgbd]).predict(*args, boxes, labels.object_ids, lift=False)
    single = rgbd.predict(*args, boxes, labels.object_ids, lift=False)
    np.testing.assert_array_equal(alone.maps.quality, single.maps.quality)
    assert [g.rect for g in alone.grasps] == [g.rect for g in single.grasps]
    bigger = _untrained("ggcnn")
    bigger.config = GraspNetConfig(arch="ggcnn", input_size=96)
    with pytest.raises(ValueError, match="share input size"):
        GraspEnsemble([rgbd, bigger])
    with pytest.raises(ValueError, match="at least one"):
        GraspEnsemble([])


def test_bundled_ensemble_is_the_default(box_scene, tmp_path: Path):
    from models.grasp_predict import DEFAULT_GRASPS, GraspEnsemble

    pair = GraspPredictor.load(DEFAULT_GRASPS)
    assert isinstance(pair, GraspEnsemble) and pair.name == "grconvnet+ggcnn"
    assert pair.views == [4, 2] and GraspPredictor.load("ensemble", views=1).views == [1, 1]
    store = Store(box_scene.parent)
    result = evaluate_grasps(store, pair, progress=False)
    assert result["arch"] == "grconvnet+ggcnn" and result["views"] == [4, 2]
