"""The bundled checkpoints end to end: stacklens eval on the sample scenes, stacklens predict."""
import json
from pathlib import Path

import pytest

import sample_scenes
from app.cli import main
from models.loading import bundled

pytestmark = pytest.mark.skipif(not bundled("detector").exists(), reason="no bundled checkpoints")


def test_eval_on_sample_scenes_with_defaults(tmp_path: Path, capsys):
    out = tmp_path / "eval.json"
    assert main(["eval", "relations", "--data", str(sample_scenes.path()), "--json", str(out)]) == 0
    metrics = json.loads(out.read_text())
    for key in ("mAP", "OR", "OP", "IA", "IA_by_count", "Rel", "per_class", "n_images",
                "ms_per_image"):
        assert key in metrics
    assert metrics["n_images"] == len([p for p in sample_scenes.path().iterdir()
                                       if (p / "scene.json").exists()])
    assert 0.0 <= metrics["mAP"] <= 1.0
    assert "IA by object count" in capsys.readouterr().out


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
