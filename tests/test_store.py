import json
import time
from pathlib import Path

import pytest

from annotator import FormatError, Relation, Store
from annotator.store import INDEX_FILE
from scene_factory import make_box_scene


def test_lists_loads_and_saves(tmp_path: Path):
    for k in range(3):
        make_box_scene(tmp_path, 3 + k, f"s{k}")
    store = Store(tmp_path)
    assert store.keys() == ["s0", "s1", "s2"]
    assert [s.n_objects for s in store.summaries()] == [3, 4, 5]
    assert (tmp_path / INDEX_FILE).exists()
    scene, labels = store.load("s1")
    assert scene.id == "s1" and len(labels.objects) == 4
    edited = labels.__class__(labels.objects, labels.relations + (Relation(4, 3),), "reviewed")
    store.save_labels("s1", edited, scene.camera)
    assert store.summary("s1").status == "reviewed"
    assert Store(tmp_path).summary("s1").n_relations == len(edited.relations)


def test_rejects_path_escapes(tmp_path: Path):
    make_box_scene(tmp_path / "a", 2, "s0")
    store = Store(tmp_path / "a")
    for key in ("..", "../a/s0", "/etc", ".hidden", ""):
        with pytest.raises(FormatError):
            store.load(key)


def test_broken_labels_summarised_not_raised(tmp_path: Path):
    make_box_scene(tmp_path, 2, "s0")
    (tmp_path / "s0" / "labels.json").write_text("{oops")
    summary = Store(tmp_path).summary("s0")
    assert summary.status == "error" and "valid JSON" in summary.error


def test_damaged_index_is_ignored(tmp_path: Path):
    make_box_scene(tmp_path, 2, "s0")
    (tmp_path / INDEX_FILE).write_text(json.dumps({"version": 1, "scenes": {"s0": {"bad": 1}}}))
    assert Store(tmp_path).summary("s0").n_objects == 2


def test_lists_thousands_quickly(tmp_path: Path):
    src = make_box_scene(tmp_path / "src", 2, "s")
    root = tmp_path / "many"
    root.mkdir()
    scene_json = (src / "scene.json").read_text()
    labels_json = (src / "labels.json").read_text()
    for k in range(2000):
        d = root / f"scene-{k:05d}"
        d.mkdir()
        (d / "scene.json").write_text(scene_json)
        (d / "labels.json").write_text(labels_json)
    t = time.perf_counter()
    store = Store(root)
    keys = store.keys()
    assert len(keys) == 2000 and keys[0] == "scene-00000"
    store.summaries()
    assert Store(root).summary("scene-01999").n_objects == 2
    # generous bound: a regression to loading every image would take minutes, not seconds
    assert time.perf_counter() - t < 30
