"""The scene generator: deterministic files, valid native format, exact rebuild, re-sampling."""
from __future__ import annotations

import filecmp
import json
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from annotator import RelationGraph, load_labels, load_scene
from sim import generate, generate_dataset, generate_scene, rebuild_world, viewpoint, world
from sim.rebuild import scene_lighting, scene_view
from sim.scene_options import SceneOptions
from sim.render import render

SEED = 11


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Three small scenes made in one process."""
    out = tmp_path_factory.mktemp("gen") / "one"
    generate_dataset(out, 3, seed=SEED, split="val", progress=False)
    return out


def _files(root: Path) -> list[str]:
    return sorted(str(f.relative_to(root)) for f in root.rglob("*") if f.is_file())


def _same_tree(a: Path, b: Path) -> bool:
    files = _files(a)
    return files == _files(b) and all(filecmp.cmp(a / f, b / f, shallow=False) for f in files)


def test_writes_scene_folders_named_by_split_seed_and_index(dataset):
    assert sorted(d.name for d in dataset.iterdir()) == [f"val-s{SEED}-0000{i}" for i in range(3)]
    for d in dataset.iterdir():
        assert sorted(f.name for f in d.iterdir()) == ["depth.png", "instances.png", "labels.json",
                                                       "rgb.png", "scene.json"]


def test_same_seed_gives_identical_bytes_for_any_worker_count_and_shard(dataset, tmp_path):
    generate_dataset(tmp_path / "two", 3, seed=SEED, split="val", workers=2, progress=False)
    assert _same_tree(dataset, tmp_path / "two")
    # A shard made on its own (another machine, another process history) is identical too.
    generate_scene(tmp_path / "shard", SEED, 2, split="val")
    name = f"val-s{SEED}-00002"
    assert _same_tree(dataset / name, tmp_path / "shard" / name)


def test_scene_and_labels_load_strictly_and_agree_with_the_images(dataset):
    for d in sorted(dataset.iterdir()):
        scene = load_scene(d)
        labels = load_labels(d, scene.camera)  # validates boxes against the image and acyclicity
        assert scene.source == "synthetic" and scene.generator["split"] == "val"
        assert labels.status == "labeled" and labels.updated_by == "stacklens generate"
        assert labels.updated_at is None
        instances = scene.instances()
        assert sorted(np.unique(instances)) == [0] + [o.id for o in labels.objects]
        for obj in labels.objects:
            ys, xs = np.nonzero(instances == obj.instance)
            assert obj.bbox == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert [o["instance"] for o in scene.objects] == [o.id for o in labels.objects]
        RelationGraph.from_labels(labels)  # acyclic
        depth = scene.depth_mm()
        assert depth[instances > 0].min() > 0
        text = (d / "scene.json").read_text()
        assert "time" not in json.loads(text)["provenance"]


def test_rebuild_reproduces_poses_and_the_rendering(dataset):
    d = sorted(dataset.iterdir())[0]
    scene = load_scene(d)
    client = world.connect()
    try:
        bodies = rebuild_world(client, scene)
        for entry in scene.objects:
            body = bodies[entry["instance"]]
            pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
            assert np.allclose(pos, entry["pose"]["position"], atol=1e-12)
            assert np.allclose(quat, entry["pose"]["quaternion_xyzw"], atol=1e-12)
        instance_of = {b: i for i, b in bodies.items()}
        frame = render(client, scene_view(scene), scene_lighting(scene), instance_of)
        assert np.array_equal(frame.instances, scene.instances())
        assert np.array_equal(frame.depth_mm, scene.depth_mm())
        assert np.array_equal(frame.rgb, scene.rgb())
    finally:
        p.disconnect(client)


def test_an_object_falling_off_the_table_re_samples_the_scene(monkeypatch):
    real = generate.place_objects
    calls = []

    def push_one_off(client, n, split, rng, options=SceneOptions()):
        placed = real(client, n, split, rng, options)
        if not calls:  # first attempt: shove an object over the table's edge
            world.set_pose(client, placed.bodies[0], world.Pose((0.6, 0.0, 0.1), (0, 0, 0, 1)))
            world.step(client, 120)
        calls.append(n)
        return placed

    monkeypatch.setattr(generate, "place_objects", push_one_off)
    result = generate.make_scene(SEED, 5, (2, 3), "train")
    assert result.rejections == [generate.FELL_OFF]
    assert result.scene["generator"]["attempt"] == 1
    assert result.scene["generator"]["rejected_attempts"] == [generate.FELL_OFF]
    assert all(abs(o["pose"]["position"][0]) < 0.4 for o in result.scene["objects"])


def test_barely_visible_objects_re_sample_the_scene(monkeypatch):
    real = viewpoint.visible_fractions
    attempts = []

    def first_attempt_hidden(client, view, bodies, scale=2):
        fractions = real(client, view, bodies, scale)
        if len(attempts) < viewpoint.CAMERA_TRIES:  # every view of the first attempt
            attempts.append(1)
            fractions[bodies[-1]] = 0.1
        return fractions

    monkeypatch.setattr(viewpoint, "visible_fractions", first_attempt_hidden)
    result = generate.make_scene(SEED, 6, (2, 3), "train")
    assert generate.OCCLUDED in result.rejections
    assert result.scene["generator"]["attempt"] >= 1


def test_gives_up_loudly_when_nothing_can_be_seen(monkeypatch):
    monkeypatch.setattr(viewpoint, "MIN_VISIBLE_PIXELS", 10**7)
    with pytest.raises(RuntimeError, match="barely visible"):
        generate.make_scene(SEED, 0, (2, 2), "train", max_attempts=2)
