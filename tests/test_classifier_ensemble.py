"""An ensemble of crop classifiers: the mean of its members' probabilities, one checkpoint that
loads as an object model, clear refusals, the pipeline and the command."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Store
from app.cli import main
from models.catalog import find_models
from models.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from models.classifier_ensemble import ENSEMBLE_KIND, ClassifierEnsemble, combine_classifiers
from models.crop_classifier import ClassifierConfig, build_crop_classifier, classify, scene_examples
from models.depth_segments import segment_objects
from models.loading import bundled, load_object_model
from scene_factory import make_box_scene

CATEGORIES = ["block", "book", "box"]


def _classifier(path: Path, seed: int, categories=CATEGORIES) -> Path:
    """An untrained (random) small classifier saved as a checkpoint: enough to test averaging."""
    torch.manual_seed(seed)
    model = build_crop_classifier(ClassifierConfig(categories=list(categories), channels=[8, 16]))
    for m in model.modules():  # running statistics of their own, so members differ in eval too
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
    save_checkpoint(path, Checkpoint("classifier", model.config.to_dict(), model.state_dict()),
                    half=False)
    return path


@pytest.fixture(scope="module")
def scene_examples_and_members(tmp_path_factory):
    root = tmp_path_factory.mktemp("ens")
    make_box_scene(root / "scenes", n_objects=4, scene_id="s0")
    scene, _ = Store(root / "scenes").load("s0")
    a, b = _classifier(root / "a.pt", 0), _classifier(root / "b.pt", 1)
    config = load_object_model(a)[1]
    segments = segment_objects(scene.rgb(), scene.depth_m(), scene.camera, config.segments)
    examples = scene_examples(segments, scene.rgb(), scene.depth_m(), scene.camera, config)
    assert len(examples) >= 3
    return root, examples, a, b


def test_the_ensemble_gives_the_mean_of_its_members(scene_examples_and_members):
    _, examples, a, b = scene_examples_and_members
    ma, mb = load_object_model(a)[0], load_object_model(b)[0]
    for flip in (True, False):
        pa, pb = classify(ma, examples, flip=flip), classify(mb, examples, flip=flip)
        assert not np.allclose(pa, pb)  # the members differ, so the mean is a real test
        both = classify(ClassifierEnsemble([ma, mb], test_time_flip=flip), examples)
        np.testing.assert_allclose(both, (pa + pb) / 2, atol=1e-6)
        np.testing.assert_allclose(both.sum(1), 1.0, atol=1e-5)
    alone = classify(ClassifierEnsemble([ma], test_time_flip=False), examples)
    np.testing.assert_allclose(alone, classify(ma, examples, flip=False), atol=1e-6)


def test_combined_checkpoint_loads_as_the_same_ensemble(scene_examples_and_members, tmp_path):
    _, examples, a, b = scene_examples_and_members
    made = combine_classifiers([a, b], tmp_path / "ens.pt", test_time_flip=False)
    ckpt = load_checkpoint(tmp_path / "ens.pt")
    assert ckpt.kind == ENSEMBLE_KIND and ckpt.config["members"] == 2
    assert [m["path"] for m in ckpt.metadata["members"]] == [str(a), str(b)]
    loaded, config = load_object_model(tmp_path / "ens.pt")
    assert isinstance(loaded, ClassifierEnsemble) and not loaded.test_time_flip
    assert config.categories == CATEGORIES
    # float16 storage: the loaded ensemble agrees with the one made to that precision
    np.testing.assert_allclose(classify(loaded, examples), classify(made, examples), atol=2e-2)


def test_members_that_do_not_fit_are_refused_by_name(scene_examples_and_members, tmp_path):
    _, _, a, _ = scene_examples_and_members
    other = _classifier(tmp_path / "other.pt", 2, categories=["box", "can"])
    with pytest.raises(CheckpointError, match="other.pt: config: differs"):
        combine_classifiers([a, other], tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="detector.pt: kind: expected a crop classifier"):
        combine_classifiers([a, bundled("detector")], tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="gsaged.pt: kind: expected a detector"):
        combine_classifiers([a, bundled("gsaged")], tmp_path / "bad.pt")
    assert not (tmp_path / "bad.pt").exists()
    broken = Checkpoint(ENSEMBLE_KIND, {"members": 2}, {})
    save_checkpoint(tmp_path / "broken.pt", broken)
    with pytest.raises(CheckpointError, match="broken.pt: config: expected member"):
        load_object_model(tmp_path / "broken.pt")


def test_pipeline_and_command_take_an_ensemble(scene_examples_and_members, tmp_path, capsys):
    from models.pipeline import Pipeline

    root, _, a, b = scene_examples_and_members
    out = tmp_path / "ens.pt"
    assert main(["ensemble", str(a), str(b), "--out", str(out), "--no-flip"]) == 0
    assert "2 classifiers, mirror pass off" in capsys.readouterr().out
    pipeline = Pipeline(detector=out, relations="geometric")
    assert isinstance(pipeline.classifier, ClassifierEnsemble)
    scene, _ = Store(root / "scenes").load("s0")
    pred = pipeline.predict(scene)
    assert set(np.unique(pred.instance_image)) - {0} == set(pred.object_ids)
    listed = find_models(tmp_path).detectors  # the Model tab's --models folder
    assert any(e.name == "ens.pt" and e.path == out for e in listed)
    assert main(["ensemble", str(a), str(tmp_path / "missing.pt"), "--out",
                 str(tmp_path / "x.pt")]) == 1
    assert "missing.pt" in capsys.readouterr().err and not (tmp_path / "x.pt").exists()
