"""The bundled checkpoints end to end: stacklens eval on the sample scenes, stacklens predict."""
import json
from pathlib import Path

import pytest

import sample_scenes
from app.cli import main
from models.loading import bundled

pytestmark = pytest.mark.skipif(not bundled("detector").exists(), reason="no bundled checkpoints")


def test_eval_on_sample_scenes_with_defaults(tmp_path: Path, capsys):
    out, per_scene = tmp_path / "eval.json", tmp_path / "scenes.jsonl"
    assert main(["eval", "relations", "--data", str(sample_scenes.path()), "--json", str(out),
                 "--per-scene", str(per_scene)]) == 0
    metrics = json.loads(out.read_text())
    check_per_scene_against_totals(per_scene, metrics)
    for key in ("mAP", "OR", "OP", "IA", "IA_by_count", "Rel", "per_class", "n_images",
                "ms_per_image"):
        assert key in metrics
    assert metrics["n_images"] == len([p for p in sample_scenes.path().iterdir()
                                       if (p / "scene.json").exists()])
    assert 0.0 <= metrics["mAP"] <= 1.0
    assert "IA by object count" in capsys.readouterr().out


def check_per_scene_against_totals(per_scene: Path, metrics: dict) -> None:
    lines = [json.loads(line) for line in per_scene.read_text().splitlines()]
    assert len(lines) == metrics["n_images"]
    assert sum(line["correct"] for line in lines) == metrics["n_correct"]
    assert metrics["IA"] == pytest.approx(metrics["n_correct"] / len(lines))
    assert sum(line["n_objects"] for line in lines) == metrics["n_objects"]
    for kind, total in metrics["relation_errors"]["by_kind"].items():
        assert sum(line["errors"][kind] for line in lines) == total
    by_count: dict = {}
    for line in lines:
        by_count.setdefault(str(line["n_objects"]), []).append(line["correct"])
    assert metrics["IA_by_count"] == pytest.approx({k: sum(v) / len(v) for k, v in by_count.items()})
    # an image is right exactly when nothing is wrong in it
    for line in lines:
        assert line["correct"] == (not any(line["errors"].values())) or line["n_objects"] < 2


def test_per_scene_jsonl_with_gt_boxes_matches_the_totals(tmp_path: Path, capsys):
    out, per_scene = tmp_path / "eval.json", tmp_path / "scenes.jsonl"
    assert main(["eval", "relations", "--data", str(sample_scenes.path()), "--boxes", "gt",
                 "--geometric", "--json", str(out), "--per-scene", str(per_scene)]) == 0
    metrics = json.loads(out.read_text())
    check_per_scene_against_totals(per_scene, metrics)
    assert 0 < metrics["n_correct"] < metrics["n_images"]  # the baseline gets some trees right
    assert "relation errors:" in capsys.readouterr().out


@pytest.mark.parametrize("relations", ["vmrn", "gvmrn", "gsaged"])
def test_eval_gt_boxes_gives_rel(tmp_path: Path, relations):
    out = tmp_path / "eval.json"
    assert main(["eval", "relations", "--data", str(sample_scenes.path()), "--boxes", "gt",
                 "--relations", relations, "--limit", "4", "--json", str(out)]) == 0
    metrics = json.loads(out.read_text())
    assert metrics["mAP"] is None and 0.0 <= metrics["Rel"] <= 1.0


def test_predict_returns_tree_and_order(tmp_path: Path, capsys):
    scene = sorted(p for p in sample_scenes.path().iterdir() if (p / "scene.json").exists())[0]
    out = tmp_path / "pred.json"
    assert main(["predict", str(scene), "--boxes", "gt", "--json", str(out)]) == 0
    pred = json.loads(out.read_text())
    ids = [o["id"] for o in pred["objects"]]
    assert sorted(pred["order"]) == sorted(ids)
    pos = {o: k for k, o in enumerate(pred["order"])}
    for r in pred["relations"]:
        assert pos[r["child"]] < pos[r["parent"]]
    assert "order:" in capsys.readouterr().out


def test_missing_checkpoint_is_a_clear_error(tmp_path: Path, capsys):
    scene = next(p for p in sample_scenes.path().iterdir() if (p / "scene.json").exists())
    assert main(["predict", str(scene), "--relations", str(tmp_path / "nope.pt")]) == 1
    assert "no such checkpoint file" in capsys.readouterr().err


def test_eval_no_split_turns_the_crease_split_off(tmp_path: Path):
    """test-s3-00003 holds a yellow box standing on a yellow box: the crease split finds both,
    ``--no-split`` (the segments before the nineteenth session) only one of them."""
    import shutil

    shutil.copytree(sample_scenes.path() / "test-s3-00003", tmp_path / "data" / "test-s3-00003")
    found = {}
    for flag in ([], ["--no-split"]):
        out = tmp_path / f"out{len(flag)}.json"
        assert main(["eval", "relations", "--data", str(tmp_path / "data"), "--threads", "1",
                     "--json", str(out)] + flag) == 0
        found[bool(flag)] = json.loads(out.read_text())["recall_any_class"]
    assert found[False] > found[True]


def test_no_final_merge_reaches_the_segments(monkeypatch, tmp_path: Path):
    """``--no-final-merge`` on eval / predict turns step 6 of the depth segments off."""
    import models.pipeline

    seen = []
    real = models.pipeline.segment_objects

    def spy(rgb, depth, camera, config=None, merge_net=None, join_gate=None):
        seen.append(config.final_merge)
        return real(rgb, depth, camera, config, merge_net, join_gate)

    monkeypatch.setattr(models.pipeline, "segment_objects", spy)
    scene = sample_scenes.path() / "val-s1-00003"
    for flag in ([], ["--no-final-merge"]):
        assert main(["predict", str(scene), "--no-shape", "--json",
                     str(tmp_path / f"p{len(flag)}.json")] + flag) == 0
    assert seen == [True, False]


def test_train_classifier_passes_init_and_lr(monkeypatch, tmp_path: Path):
    """`stacklens train classifier --init CKPT --lr LR` reaches `train_classifier` with both;
    without --lr the function's own default is kept."""
    import models.train_classifier
    from models.train import TrainReport

    seen: list[dict] = []

    def spy(data, out, **kwargs):
        seen.append(kwargs)
        return TrainReport(Path(out), 1, 0.0, 0.0, [0.0], True, "")

    monkeypatch.setattr(models.train_classifier, "train_classifier", spy)
    init = tmp_path / "c7.pt"
    base = ["train", "classifier", "--data", str(tmp_path), "--out", str(tmp_path / "ft.pt")]
    assert main(base + ["--init", str(init), "--lr", "5e-4"]) == 0
    assert main(base) == 0
    assert seen[0]["init"] == init and seen[0]["lr"] == 5e-4
    assert seen[1]["init"] is None and "lr" not in seen[1]
    # --join-gate: the examples' segments cut with step 5's gate (default: none)
    from models.loading import bundled

    assert main(base + ["--join-gate", "bundled"]) == 0
    assert seen[1]["join_gate"] is None and seen[2]["join_gate"] == bundled("join-gate")


def test_train_join_gate_needs_false_joins_and_eval_can_turn_the_gate_off(tmp_path: Path,
                                                                          capsys):
    # the sample scenes' candidate joins are all one object: nothing to learn a veto from
    assert main(["train", "join-gate", "--data", str(sample_scenes.path()),
                 "--out", str(tmp_path / "gate.pt")]) == 2
    err = capsys.readouterr().err
    assert "train join-gate: join gate: the training scenes need both true and false" in err
    assert "Traceback" not in err and not (tmp_path / "gate.pt").exists()
    assert main(["train", "join-gate", "--data", str(sample_scenes.path()), "--merge", "none",
                 "--out", str(tmp_path / "gate.pt")]) == 2
    assert "--merge none" in capsys.readouterr().err
    out = tmp_path / "eval.json"
    assert main(["eval", "relations", "--data", str(sample_scenes.path()), "--join-gate",
                 "none", "--geometric", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["n_images"] > 0
