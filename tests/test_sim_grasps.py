"""Grasp labels from simulation: candidates, floating-hand trials, rectangles, the label format
and the commands."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from annotator import FormatError, Grasp, LabeledObject, Labels, load_labels, save_labels
from app.cli import main
from sim import world
from sim.camera import View, look_at
from sim.catalog import ObjectSpec
from sim.grasp_candidates import Candidate, antipodal_mask, sample_candidates
from sim.grasp_labels import rectangle
from sim.grasp_trials import COLLISION, run_trial
from sim.panda_hand import MAX_OPENING_M, load_hand

CAMERA = np.array([0.6, 0.0, 0.7])


def _box_world(x: float, y: float, z: float, mass: float = 0.2):
    client = world.connect()
    table = world.reset_world(client)
    spec = ObjectSpec("box", "test", {"kind": "procedural", "shape": "box",
                                      "params": {"x": x, "y": y, "z": z}}, 1.0, mass=mass)
    body = world.spawn_object(client, spec, world.Pose((0.0, 0.0, z / 2), (0, 0, 0, 1)))
    hand = load_hand(client)
    state = p.saveState(physicsClientId=client)
    return client, table, body, hand, state


@pytest.fixture()
def box_world():
    client, table, body, hand, state = _box_world(0.05, 0.04, 0.06)
    yield client, table, body, hand, state
    p.disconnect(physicsClientId=client)


def test_antipodal_mask_accepts_opposite_normals_within_the_opening_only():
    p1 = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0]])
    n1 = np.array([[-1.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    p2 = np.array([[0.05, 0, 0], [0.10, 0, 0], [0.05, 0, 0], [0.05, 0, 0]])
    tilted = [math.cos(math.radians(40)), math.sin(math.radians(40)), 0.0]
    n2 = np.array([[1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0], tilted])
    # squeezable; too wide for 8 cm; normals facing each other (a gap, not a solid); 40° off
    assert antipodal_mask(p1, n1, p2, n2).tolist() == [True, False, False, False]


def test_candidates_on_a_box_are_pairs_on_opposite_side_faces(box_world):
    client, _, body, _, _ = box_world
    cands = sample_candidates(client, body, np.random.default_rng(0), 40, CAMERA)
    assert len(cands) >= 20
    half = np.array([0.025, 0.02, 0.03])
    for c in cands:
        axis = np.abs(c.axis)
        k = int(np.argmax(axis))
        assert k in (0, 1) and axis[k] > math.cos(math.radians(16))  # across x or y, not z
        # both points on the two faces perpendicular to that axis
        assert abs(abs(c.p1[k]) - half[k]) < 1e-3 and abs(abs(c.p2[k]) - half[k]) < 1e-3
        assert np.sign(c.p1[k]) != np.sign(c.p2[k])
        assert c.width == pytest.approx(2 * half[k], abs=0.01)
        assert abs(np.dot(c.approach, c.axis)) < 1e-6 and c.approach[2] < -0.5  # from above


def test_floating_hand_lifts_an_isolated_box(box_world):
    client, table, body, hand, state = box_world
    cand = Candidate(np.array([-0.025, 0.0, 0.035]), np.array([0.025, 0.0, 0.035]),
                     np.array([0.0, 0.0, -1.0]))
    result = run_trial(client, hand, state, body, [table], cand)
    assert result.success, result.reason
    assert result.opening == pytest.approx(0.05, abs=0.004)
    for c in result.contacts:  # on the two x faces, where the fingers closed
        assert abs(abs(c[0]) - 0.025) < 2e-3 and 0.0 < c[2] < 0.06
    # the saved world is untouched for the next trial
    p.restoreState(state, physicsClientId=client)
    assert world.body_pose(client, body).position == pytest.approx((0.0, 0.0, 0.03), abs=1e-6)


def test_floating_hand_holds_a_wall_thinner_than_a_tenth_of_its_opening():
    # a bowl's or tray's wall pinched at the rim: the fingers stop about 6 mm apart (the wall
    # and the contact margins), under VGN's 10 % (8 mm) rule, but both touch it and it comes
    # up: held
    client, table, body, hand, state = _box_world(0.004, 0.06, 0.05, mass=0.05)
    try:
        cand = Candidate(np.array([-0.002, 0.0, 0.035]), np.array([0.002, 0.0, 0.035]),
                         np.array([0.0, 0.0, -1.0]))
        result = run_trial(client, hand, state, body, [table], cand)
        assert result.success, result.reason
        assert 0.004 < result.opening < 0.1 * MAX_OPENING_M
    finally:
        p.disconnect(physicsClientId=client)


def test_floating_hand_fails_on_an_object_wider_than_the_gripper():
    client, table, body, hand, state = _box_world(0.12, 0.11, 0.05)
    try:
        assert sample_candidates(client, body, np.random.default_rng(0), 20, CAMERA) == []
        cand = Candidate(np.array([-0.06, 0.0, 0.025]), np.array([0.06, 0.0, 0.025]),
                         np.array([0.0, 0.0, -1.0]))
        result = run_trial(client, hand, state, body, [table], cand)
        assert not result.success and result.reason == COLLISION
    finally:
        p.disconnect(physicsClientId=client)


def test_trials_are_deterministic(box_world):
    client, table, body, hand, state = box_world
    cands = sample_candidates(client, body, np.random.default_rng(3), 6, CAMERA)
    again = sample_candidates(client, body, np.random.default_rng(3), 6, CAMERA)
    assert all(np.array_equal(a.p1, b.p1) and np.array_equal(a.approach, b.approach)
               for a, b in zip(cands, again))
    first = [run_trial(client, hand, state, body, [table], c) for c in cands]
    second = [run_trial(client, hand, state, body, [table], c) for c in reversed(cands)][::-1]
    # restoreState is exact only to the last bits (Bullet's warm-start caches), which contact
    # dynamics amplify, so trials run in another order agree in outcome and to about a
    # millimetre; the same order from a rebuilt scene gives identical files
    # (test_label_grasps_reproduces_the_generated_labels).
    assert [r.reason for r in first] == [r.reason for r in second]
    assert [r.opening for r in first] == pytest.approx([r.opening for r in second], abs=1e-3)


def test_rectangle_of_a_top_down_grasp_seen_from_above():
    view = View(look_at(np.array([0.0, 0.0, 1.0]), np.zeros(3), up=(0.0, 1.0, 0.0)), 50.0)
    cand = Candidate(np.array([-0.02, 0.0, 0.0]), np.array([0.02, 0.0, 0.0]),
                     np.array([0.0, 0.0, -1.0]))
    g = rectangle(view, cand, (cand.p1, cand.p2))
    f = view.K[0, 0]
    assert (g.cx, g.cy) == pytest.approx(tuple(view.K[:2, 2]), abs=0.01)
    assert g.w == pytest.approx(f * 0.06, rel=1e-3)  # 4 cm object + 1 cm clearance each side
    assert g.h == pytest.approx(f * 0.021, rel=1e-3)  # finger pad width
    assert abs(g.theta_deg) < 1e-6 or abs(abs(g.theta_deg) - 180) < 1e-6
    assert g.contacts == ((-0.02, 0.0, 0.0), (0.02, 0.0, 0.0))
    assert g.approach == (0.0, 0.0, -1.0)


def test_grasp_contacts_round_trip_and_older_files_still_load(tmp_path):
    grasp = Grasp(10.5, 20.0, 30.0, 8.0, -12.5, contacts=((0.1, 0.2, 0.03), (0.15, 0.2, 0.03)),
                  approach=(0.0, 0.0, -1.0))
    labels = Labels((LabeledObject(1, "box", (0, 0, 40, 40), 1, (grasp, Grasp(1, 2, 3, 4, 5))),))
    save_labels(tmp_path, labels)
    assert load_labels(tmp_path) == labels
    data = json.loads((tmp_path / "labels.json").read_text())
    assert "contacts" not in data["objects"][0]["grasps"][1]  # plain rectangles stay plain
    data["objects"][0]["grasps"][0]["contacts"] = [[0.1, 0.2], [0.1, 0.2, 0.3]]
    (tmp_path / "labels.json").write_text(json.dumps(data))
    with pytest.raises(FormatError, match=r"objects\[0\]\.grasps\[0\]\.contacts"):
        load_labels(tmp_path)
    data["objects"][0]["grasps"][0]["contacts"] = [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]]
    data["objects"][0]["grasps"][0]["approach"] = [0.0, 0.0, -2.0]
    (tmp_path / "labels.json").write_text(json.dumps(data))
    with pytest.raises(FormatError, match=r"grasps\[0\]\.approach"):
        load_labels(tmp_path)


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("grasps") / "data"
    assert main(["generate", "--out", str(out), "--n", "1", "--seed", "4", "--objects", "2", "3",
                 "--split", "val", "--grasps", "--per-object", "4"]) == 0
    return out


def test_generate_with_grasps_writes_rectangles_on_the_objects(generated):
    from annotator import load_scene

    folder = next(generated.iterdir())
    scene = load_scene(folder)
    labels = load_labels(folder, scene.camera)
    grasps = [(o, g) for o in labels.objects for g in o.grasps]
    assert grasps, "no object got a grasp"
    inst = scene.instances()
    for obj, g in grasps:
        assert 0 <= g.cx < scene.camera.width and 0 <= g.cy < scene.camera.height
        assert inst[int(g.cy), int(g.cx)] in (obj.instance, 0)  # centre on the object (or its edge)
        pose = next(e["pose"]["position"] for e in scene.objects if e["instance"] == obj.instance)
        for c in g.contacts:
            assert np.linalg.norm(np.subtract(c, pose)) < 0.2
        assert np.linalg.norm(np.subtract(*g.contacts)) < 0.08


def test_label_grasps_reproduces_the_generated_labels(generated, capsys):
    folder = next(generated.iterdir())
    before = (folder / "labels.json").read_bytes()
    assert main(["label-grasps", str(generated), "--per-object", "4", "--seed", "4"]) == 0
    assert (folder / "labels.json").read_bytes() == before
    out = capsys.readouterr().out
    assert "trials/s" in out and "with at least one grasp" in out


def test_label_grasps_names_a_scene_the_simulator_cannot_rebuild(box_scene, capsys):
    before = (box_scene / "labels.json").read_bytes()
    assert main(["label-grasps", str(box_scene.parent)]) == 1
    out = capsys.readouterr().out
    assert "skipped" in out and str(box_scene / "scene.json") in out
    assert (box_scene / "labels.json").read_bytes() == before


def test_try_grasp_replays_a_stored_grasp_and_misses_beside_the_object(generated):
    from annotator import load_scene
    from sim.grasp_labels import try_grasp
    from sim.grasp_trials import MISSED

    folder = next(generated.iterdir())
    scene = load_scene(folder)
    labels = load_labels(folder, scene.camera)
    obj = next(o for o in labels.objects if o.grasps)
    client = world.connect()
    try:
        results = []
        for g in obj.grasps[:4]:
            a, b = (np.array(c) for c in g.contacts)
            results.append(try_grasp(client, scene, labels, obj.id, (a + b) / 2, b - a,
                                     g.approach))
        assert any(r.success for r in results), [r.reason for r in results]
        a, b = (np.array(c) for c in obj.grasps[0].contacts)
        beside = try_grasp(client, scene, labels, obj.id, (a + b) / 2 + [0, 0, 0.25], b - a,
                           obj.grasps[0].approach)
        assert not beside.success and beside.reason == MISSED
    finally:
        p.disconnect(physicsClientId=client)
