"""OP2L, the three relation heads, relation filtering, checkpoints."""
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from annotator import Store
from models.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from models.data import load_sample
from models.detector import DetectorConfig, build_detector
from models.loading import load_detector, load_relations
from models.op2l import GEOMETRY_DIM, ObjectPairPooling, ordered_pairs, union_boxes
from models.relations import ARCHS, RelationConfig, RelationNet, pair_probabilities
from models.relations.filtering import keep_pairs
from scene_factory import make_box_scene

CATS = ["block", "book", "box"]


def fake_features(seed=0, requires_grad=False):
    g = torch.Generator().manual_seed(seed)
    return {k: torch.randn(1, 128, h, w, generator=g, requires_grad=requires_grad)
            for k, (h, w) in {"0": (30, 40), "1": (15, 20), "2": (8, 10)}.items()}


def test_op2l_shapes_and_gradient_flow():
    feats = fake_features(requires_grad=True)
    boxes = [torch.tensor([[10., 10, 100, 100], [50, 50, 200, 200], [300, 10, 320, 40]])]
    pooled = ObjectPairPooling(["0", "1", "2"], 7)(feats, boxes, [(240, 320)])[0]
    assert pooled.objects.shape == (3, 128, 7, 7)
    assert pooled.unions.shape == (3, 128, 7, 7)  # (i, j) and (j, i) share one union
    assert pooled.pair_unions().shape == (6, 128, 7, 7)
    assert pooled.union_index.tolist() == [0, 1, 0, 2, 1, 2]
    assert pooled.pairs.tolist() == [[0, 1], [0, 2], [1, 0], [1, 2], [2, 0], [2, 1]]
    assert pooled.geometry.shape == (6, GEOMETRY_DIM)
    assert torch.equal(union_boxes(boxes[0], ordered_pairs(3))[0], torch.tensor([10., 10, 200, 200]))
    (pooled.objects.sum() + pooled.pair_unions().sum()).backward()
    # each box is pooled from the FPN level that fits its size; the small ones use level "0"
    assert feats["0"].grad.abs().sum() > 0


@pytest.mark.parametrize("arch", ARCHS)
def test_head_gradients_reach_feature_maps(arch):
    feats = fake_features(requires_grad=True)
    net = RelationNet(RelationConfig(arch=arch))
    out = net(feats, [torch.tensor([[10., 10, 100, 100], [60, 60, 150, 150]])], [(240, 320)])[0]
    assert out.logits.shape == (2, 3) and out.scored.all()
    out.logits[out.scored].sum().backward()
    assert feats["0"].grad.abs().sum() > 0


def test_relation_filtering_keeps_touching_pairs(tmp_path):
    # every pair related in the labels (touching) must survive the δ = 0.05 filter
    for n in (3, 5, 7):
        store = Store(make_box_scene(tmp_path, n, f"s{n}").parent)
        s = load_sample(store, f"s{n}", CATS)
        pairs = ordered_pairs(len(s.boxes))
        keep = keep_pairs(s.boxes, pairs, (480, 640), 0.05)
        related = s.pair_labels[pairs[:, 0], pairs[:, 1]] != 3
        assert keep[torch.from_numpy(related)].all()
    far = torch.tensor([[0., 0, 10, 10], [600, 400, 640, 480]])
    assert not keep_pairs(far, ordered_pairs(2), (480, 640)).any()


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    for k, n in enumerate((2, 3, 4, 5)):
        make_box_scene(root, n, f"t{k}")
    store = Store(root)
    return [load_sample(store, key, CATS) for key in store.keys()]


def pooled_examples(samples):
    """Offline training examples of the tiny set, pooled from fixed random feature maps at
    the detector's 320×240 input scale."""
    from models.train import PairExample

    pool = ObjectPairPooling(["0", "1", "2"], 7)
    examples = []
    for k, s in enumerate(samples):
        boxes = s.boxes * 0.5
        pooled = pool(fake_features(k), [boxes], [(240, 320)])[0]
        targets = torch.as_tensor(s.pair_labels[pooled.pairs[:, 0], pooled.pairs[:, 1]] - 1)
        examples.append(PairExample(pooled, boxes, (240, 320), targets, False))
    return examples


@pytest.mark.parametrize("arch", ARCHS)
def test_each_head_overfits_a_tiny_set(arch, tiny_set):
    torch.manual_seed(0)
    net = RelationNet(RelationConfig(arch=arch, dim=32))
    examples = [(e.pooled, e.boxes, e.targets) for e in pooled_examples(tiny_set)]
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)

    def fits() -> bool:
        net.eval()
        with torch.no_grad():
            for pooled, boxes, targets in examples:
                out = net.forward_pooled(pooled, boxes, (240, 320))
                if not torch.equal(out.logits.argmax(1)[out.scored], targets[out.scored]):
                    return False
        return True

    for step in range(300):
        if step % 10 == 0 and fits():
            break
        net.train()
        loss = 0
        for pooled, boxes, targets in examples:
            out = net.forward_pooled(pooled, boxes, (240, 320))
            loss = loss + F.cross_entropy(out.logits[out.scored], targets[out.scored])
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert fits(), f"{arch} did not fit {len(examples)} scenes in 300 steps"
    with torch.no_grad():
        for pooled, boxes, targets in examples:
            out = net.forward_pooled(pooled, boxes, (240, 320))
            assert (out.logits.argmax(1)[~out.scored] == 2).all()  # filtered: no relation
            assert pair_probabilities(out, len(boxes)).shape == (len(boxes), len(boxes), 3)


def test_checkpoint_round_trip(tmp_path: Path):
    net = RelationNet(RelationConfig(arch="gsaged", dim=64))
    path = tmp_path / "rel.pt"
    save_checkpoint(path, Checkpoint("relations", net.config.to_dict(), net.state_dict(),
                                     {"detector_checkpoint": "detector.pt"}))
    loaded, config, meta = load_relations(path)
    assert config == net.config and meta["detector_checkpoint"] == "detector.pt"
    for (k, a), (_, b) in zip(net.state_dict().items(), loaded.state_dict().items()):
        assert torch.allclose(a.float(), b.float(), atol=1e-2 * (1 + a.abs().max().item())), k
    det_cfg = DetectorConfig(categories=CATS)
    det = build_detector(det_cfg)
    save_checkpoint(tmp_path / "det.pt", Checkpoint("detector", det_cfg.to_dict(), det.state_dict()))
    det2, cfg2 = load_detector(tmp_path / "det.pt")
    assert cfg2.categories == CATS


def test_corrupt_or_mismatched_checkpoint_gives_clear_error(tmp_path: Path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt: not a readable StackLens checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    net = RelationNet(RelationConfig(arch="vmrn", dim=64))
    cfg = RelationConfig(arch="vmrn", dim=32).to_dict()  # config does not fit the weights
    save_checkpoint(tmp_path / "mm.pt", Checkpoint("relations", cfg, net.state_dict()))
    with pytest.raises(CheckpointError, match="mm.pt: weights do not fit"):
        load_relations(tmp_path / "mm.pt")
    with pytest.raises(CheckpointError, match="expected a detector checkpoint"):
        load_detector(tmp_path / "mm.pt")
    # a pickle with code in it is refused by weights_only loading
    import pickle

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    (tmp_path / "evil.pt").write_bytes(pickle.dumps(Evil()))
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(tmp_path / "evil.pt")


def test_gsaged_sampling_only_picks_neighbours():
    from models.relations.gsaged import pair_neighbours, sample_neighbours

    pairs = ordered_pairs(4)
    shares = pair_neighbours(pairs)
    picked = sample_neighbours(shares, 8, torch.Generator().manual_seed(0))
    assert picked.shape == (12, 8)
    assert shares.gather(1, picked).all()
    # without replacement while enough neighbours exist (each pair has 10 here)
    few = sample_neighbours(shares, 5, torch.Generator().manual_seed(1))
    assert all(len(set(row.tolist())) == 5 for row in few)
    lonely = sample_neighbours(torch.zeros(2, 2, dtype=torch.bool), 3, None)
    assert lonely.tolist() == [[0, 0, 0], [1, 1, 1]]


def test_gvmrn_forward_scatters_filtered_pairs_as_no_relation():
    net = RelationNet(RelationConfig(arch="gvmrn")).eval()
    boxes = torch.tensor([[10., 10, 60, 60], [50, 50, 100, 100], [280, 200, 320, 240]])
    with torch.no_grad():
        out = net(fake_features(), [boxes], [(240, 320)])[0]
    assert out.pairs.tolist() == ordered_pairs(3).tolist()
    assert out.scored.tolist() == [True, False, True, False, False, False]
    probs = pair_probabilities(out, 3)
    assert probs[0, 2, 2] > 0.99 and probs[2, 1, 2] > 0.99


def test_relation_training_is_deterministic_and_resumable(tmp_path, tiny_set):
    from models.train import fit_relation_head

    examples = pooled_examples(tiny_set)
    config = RelationConfig(arch="gsaged", dim=32)

    def run(out, limit=None):
        return fit_relation_head(examples, config, out, tmp_path, epochs=2, seed=3, lr=1e-3,
                                 online_weight=0.5, command="test", limit_minutes=limit, meta={})

    run(tmp_path / "a.pt")
    run(tmp_path / "b.pt", limit=0)  # stops after epoch 1 and keeps its resume state
    assert (tmp_path / "b.pt.train-state").exists()
    report = run(tmp_path / "b.pt")  # picks up at epoch 2
    assert report.epochs == 2 and not (tmp_path / "b.pt.train-state").exists()
    a = load_checkpoint(tmp_path / "a.pt").state_dict
    b = load_checkpoint(tmp_path / "b.pt").state_dict
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_head_finds_itstraining_detector(tmp_path):
    from models.loading import bundled, training_detector

    assert training_detector(None, tmp_path / "h.pt") == bundled("detector")
    # a recorded path from another machine: the file of that name next to the head wins
    (tmp_path / "my_detector.pt").write_bytes(b"")
    assert training_detector("/elsewhere/my_detector.pt", tmp_path / "h.pt") == tmp_path / "my_detector.pt"
    # the bundled heads record models/checkpoints/detector.pt: found from any working directory
    assert training_detector("models/checkpoints/detector.pt", tmp_path / "h.pt") in (
        Path("models/checkpoints/detector.pt"), bundled("detector"))
    assert training_detector("/nowhere/x.pt", tmp_path / "h.pt") == Path("/nowhere/x.pt")


def test_detector_training_is_deterministic_and_resumable(tmp_path):
    from models.train import _load_state, train_detector

    for k, n in enumerate((3, 4)):
        make_box_scene(tmp_path / "data", n, f"d{k}")

    def run(out, limit=None):
        return train_detector(tmp_path / "data", out, input_kind="rgbd", epochs=2, seed=1,
                              batch_size=2, limit_minutes=limit)

    run(tmp_path / "a.pt")
    run(tmp_path / "b.pt", limit=0)  # stops after epoch 1 and keeps its resume state
    # the state must load with weights_only=True (no numpy scalars in the scheduler state)
    assert _load_state(tmp_path / "b.pt")["epoch"] == 1
    report = run(tmp_path / "b.pt")
    assert report.epochs == 2 and not (tmp_path / "b.pt.train-state").exists()
    a = load_checkpoint(tmp_path / "a.pt").state_dict
    b = load_checkpoint(tmp_path / "b.pt").state_dict
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_online_examples_from_depth_segments_carry_their_masks(tmp_path):
    """The heads' online examples from the bundled depth segments + classifier: matched to the
    labels by IoU, labelled by their match, with mask points (the descriptors' source flag)."""
    import shutil

    from models.loading import bundled, load_object_model
    from models.train import _segment_detections, cache_pair_examples

    src = Path(__file__).parent.parent / "sample_scenes"
    keys = sorted(p.name for p in src.iterdir() if (p / "scene.json").exists())[:3]
    for k in keys:
        shutil.copytree(src / k, tmp_path / k)
    detector, config = load_detector(bundled("detector"))
    classifier, _ = load_object_model(bundled("classifier"))
    store = Store(tmp_path)
    samples = [load_sample(store, k, config.categories, config.input) for k in store.keys()]
    pooling = RelationConfig(in_channels=config.fpn_channels, depth_geometry=True)
    from models.loading import load_named_merge_net

    merge = load_named_merge_net("bundled")  # the segments as the pipeline cuts them
    assert merge is not None
    examples = cache_pair_examples(samples, detector, config, pooling, segments_classifier=classifier,
                                   segments_merge=merge)
    online = [e for e in examples if e.online]
    assert online, "the segments of the sample scenes match no labelled object"
    assert len(examples) == 2 * len(samples) + len(online)  # GT twice (masks, box pixels)
    for e in online:
        assert (e.pooled.geometry[:, -1] == 1).all()  # mask points, not box pixels
    s = samples[0]
    boxes, gt_index, masks = _segment_detections(classifier, s, merge)
    assert len(boxes) == len(gt_index) and masks.max() <= len(boxes)
    assert len(set(gt_index.tolist())) == len(gt_index)  # one segment per labelled object
    from models.metrics import iou

    overlaps = iou(boxes.numpy(), s.boxes.numpy()[gt_index])
    assert (overlaps.diagonal() > 0.5).all()


def test_train_relations_on_two_folders_records_both(tmp_path, capsys):
    """`stacklens train relations --data A B` trains on both folders (e.g. 2–5 and 6–12 object
    scenes) and the checkpoint says so, and where its online examples came from."""
    from app.cli import main

    make_box_scene(tmp_path / "few", 2, "a")
    make_box_scene(tmp_path / "many", 6, "b")
    detector = tmp_path / "det.pt"
    save_checkpoint(detector, Checkpoint("detector", DetectorConfig(categories=CATS).to_dict(),
                                         build_detector(DetectorConfig(categories=CATS)).state_dict(), {}))
    out = tmp_path / "head.pt"
    assert main(["train", "relations", "--data", str(tmp_path / "few"), str(tmp_path / "many"),
                 "--detector", str(detector), "--objects", "detector", "--out", str(out),
                 "--arch", "gsaged", "--epochs", "1", "--threads", "1", "--near-dm", "1.0"]) == 0
    assert load_checkpoint(out).config["near_dm"] == 1.0
    meta = load_checkpoint(out).metadata
    assert meta["data_folders"] == [str(tmp_path / "few"), str(tmp_path / "many")]
    assert meta["online_examples"] == "detector boxes"
    # 2 GT point sources per scene; an untrained detector finds nothing to match
    assert meta["n_examples"] == 4
    # --objects must be a crop classifier: a clear message, not a traceback
    assert main(["train", "relations", "--data", str(tmp_path / "few"), "--detector", str(detector),
                 "--objects", str(detector), "--out", str(tmp_path / "bad.pt"), "--epochs", "1"]) == 1
    assert "need a crop classifier" in capsys.readouterr().err
    assert main(["train", "detector", "--data", str(tmp_path / "few"), str(tmp_path / "many"),
                 "--out", str(tmp_path / "d.pt")]) == 2
    assert "--data takes one folder" in capsys.readouterr().err


def test_near_filter_leaves_far_pairs_unscored_in_training_and_inference():
    """With near_dm, pairs whose objects are ≥ near_dm apart (either direction) are never
    pooled or scored: no relation, ``scored`` False; training sees only the near ones."""
    from models.depth_geometry import CLOSEST, DEPTH_GEOMETRY_DIM

    torch.manual_seed(0)
    boxes = torch.tensor([[10., 10, 60, 60], [40., 40, 100, 100], [200., 150, 260, 220]])
    n = len(boxes)
    table = torch.zeros(n, n, DEPTH_GEOMETRY_DIM)
    table[..., CLOSEST] = 1.0  # far apart …
    table[0, 1, CLOSEST] = 0.05  # … except 0 and 1 (0.5 cm), one direction is enough
    config = RelationConfig(arch="gsaged", dim=32, depth_geometry=True, near_dm=1.0)
    net = RelationNet(config).eval()
    with torch.no_grad():
        out = net(fake_features(), [boxes], [(240, 320)], [table])[0]
    scored = {tuple(p) for p in out.pairs[out.scored].tolist()}
    assert scored == {(0, 1), (1, 0)}
    assert (out.logits[~out.scored].argmax(1) == 2).all()
    # the cached training path selects the same pairs
    pooled = ObjectPairPooling(["0", "1", "2"], 7)(fake_features(), [boxes], [(240, 320)])[0]
    pooled = pooled.with_pair_table(table)
    sub, keep = net.select_pooled(pooled, n)
    assert {tuple(p) for p in sub.pairs.tolist()} == {(0, 1), (1, 0)} and keep.sum() == 2
    assert torch.equal(sub.pair_unions(), pooled.pair_unions()[keep])
    # without near_dm every pair is scored (the bundled heads before it)
    plain = RelationNet(RelationConfig(arch="gsaged", dim=32, depth_geometry=True)).eval()
    with torch.no_grad():
        assert plain(fake_features(), [boxes], [(240, 320)], [table])[0].scored.all()
