import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from annotator import (FormatError, Grasp, LabeledObject, Labels, Relation, load_labels, load_scene,
                       save_labels, validate_folder, validate_scene)
from annotator.native_format import LABELS_FILE, SCENE_FILE


def _edit_json(path: Path, fn) -> None:
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_round_trip(box_scene: Path):
    scene = load_scene(box_scene)
    labels = load_labels(box_scene, scene.camera)
    assert scene.id == "box-scene" and scene.source == "synthetic"
    assert scene.rgb().shape == (480, 640, 3)
    assert scene.depth_mm().dtype == np.uint16
    assert set(np.unique(scene.instances())) == {0, 1, 2, 3, 4}
    edited = Labels(labels.objects[:2] + (LabeledObject(9, "mug", (1, 2, 30, 40), None,
                                                        (Grasp(10, 20, 30, 8, -45.0),)),),
                    (Relation(2, 1), Relation(9, 2)), "reviewed").stamped("alice")
    save_labels(box_scene, edited, scene.camera)
    again = load_labels(box_scene, scene.camera)
    assert again == edited
    assert again.updated_by == "alice" and again.updated_at


def test_save_is_atomic_and_refuses_invalid(box_scene: Path):
    scene = load_scene(box_scene)
    before = (box_scene / LABELS_FILE).read_bytes()
    bad = Labels(load_labels(box_scene).objects, (Relation(1, 2), Relation(2, 1)), "labeled")
    with pytest.raises(FormatError, match="cycle"):
        save_labels(box_scene, bad, scene.camera)
    assert (box_scene / LABELS_FILE).read_bytes() == before
    assert not [p for p in os.listdir(box_scene) if p.endswith(".tmp")]


def test_missing_file(box_scene: Path):
    (box_scene / "depth.png").unlink()
    with pytest.raises(FormatError, match=r"depth.png: depth: an existing image file"):
        load_scene(box_scene).depth_mm()
    with pytest.raises(FormatError, match=r"scene.json: file: an existing file"):
        load_scene(box_scene.parent / "nope")


def test_wrong_schema_version(box_scene: Path):
    _edit_json(box_scene / SCENE_FILE, lambda d: d.update(schema="stacklens.scene/7"))
    with pytest.raises(FormatError) as info:
        load_scene(box_scene)
    assert info.value.field == "schema" and "version 1" in str(info.value)


def test_cycle_in_labels(box_scene: Path):
    _edit_json(box_scene / LABELS_FILE,
               lambda d: d["relations"].append({"child": 1, "parent": 3}))
    with pytest.raises(FormatError) as info:
        load_labels(box_scene)
    assert info.value.field == "relations"
    assert "cycle" in str(info.value) and "1" in str(info.value)


def test_bbox_outside_image(box_scene: Path):
    def push(d):
        d["objects"][0]["bbox"] = [600, 10, 700, 50]
    _edit_json(box_scene / LABELS_FILE, push)
    scene = load_scene(box_scene)
    with pytest.raises(FormatError, match=r"objects\[0\]\.bbox: a box inside the 640×480 image"):
        load_labels(box_scene, scene.camera)


def test_depth_of_wrong_size(box_scene: Path):
    Image.fromarray(np.zeros((240, 320), np.uint16)).save(box_scene / "depth.png")
    with pytest.raises(FormatError, match=r"640×480 pixels .* got 320×240"):
        load_scene(box_scene).depth_mm()
    problems = validate_scene(box_scene)
    assert [p.field for p in problems] == ["size"]


def test_corrupt_json_names_line(box_scene: Path):
    (box_scene / LABELS_FILE).write_text('{"schema": "stacklens.labels/1",\n "objects": [}')
    with pytest.raises(FormatError, match=r"labels.json: line 2: valid JSON"):
        load_labels(box_scene)


def test_image_path_cannot_escape_scene_folder(box_scene: Path):
    _edit_json(box_scene / SCENE_FILE, lambda d: d["images"].update(rgb="../../etc/passwd"))
    with pytest.raises(FormatError, match="inside the scene folder"):
        load_scene(box_scene)


def test_empty_scene(tmp_path: Path, box_scene: Path):
    _edit_json(box_scene / LABELS_FILE, lambda d: d.update(objects=[], relations=[]))
    problems = validate_scene(box_scene)
    assert any("at least one object" in str(p) for p in problems)
    empty = tmp_path / "empty"
    empty.mkdir()
    n, problems = validate_folder(empty)
    assert n == 0 and "at least one scene folder" in str(problems[0])


def test_validate_folder_lists_every_problem(box_scene: Path):
    from scene_factory import make_box_scene

    make_box_scene(box_scene.parent, 3, "good")
    bad = make_box_scene(box_scene.parent, 3, "bad")
    _edit_json(bad / LABELS_FILE, lambda d: d.update(status="done"))
    (box_scene.parent / "stray").mkdir()
    (box_scene.parent / "stray" / "x.txt").write_text("x")
    n, problems = validate_folder(box_scene.parent)
    assert n == 3
    text = "\n".join(map(str, problems))
    assert "stray: scene.json" in text and "bad/labels.json: status" in text
    assert "good" not in text


def test_instance_value_missing(box_scene: Path):
    _edit_json(box_scene / LABELS_FILE, lambda d: d["objects"][0].update(instance=42))
    problems = validate_scene(box_scene)
    assert [p.field for p in problems] == ["objects[0].instance"]


def test_validate_cli(box_scene: Path, capsys):
    from app.cli import main

    assert main(["validate", str(box_scene.parent)]) == 0
    _edit_json(box_scene / SCENE_FILE, lambda d: d.update(schema="stacklens.scene/2"))
    assert main(["validate", str(box_scene.parent)]) == 1
    out = capsys.readouterr().out
    assert "scene.json: schema:" in out
