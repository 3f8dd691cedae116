"""The closed loop: the simulated camera looks again before each pick (``sim.observe``), and the
arm takes the model's next object from that view (``app.replanned_order``)."""
from __future__ import annotations

import shutil
import subprocess
import sys
from functools import partial
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from annotator import Store
from app.replanned_order import bench_replanner
from sim.arm import ArmConfig, ArmRun
from sim.observe import observe
from sim.scene_world import PreviewUnavailable, build_world
from sim.sequence import analytic_plan
from sim.sequence_bench import bench_sequence

from test_sim_arm import two_box_stack

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


@pytest.fixture
def clients():
    arm, camera = p.connect(p.DIRECT), p.connect(p.DIRECT)
    yield arm, camera
    p.disconnect(arm)
    p.disconnect(camera)


def test_looking_at_an_untouched_scene_gives_back_its_images(clients):
    scene, labels = Store(SAMPLES).load("test-s2-00001")
    scene_world = build_world(clients[0], scene, labels)
    view = observe(clients[1], scene, scene_world, labels.object_ids)
    assert np.array_equal(view.rgb(), scene.rgb())
    assert np.array_equal(view.depth_mm(), scene.depth_mm())
    # the view's masks hold labelled ids: the same pixels as the saved instance masks
    saved = scene.instances()
    for obj in labels.objects:
        assert np.array_equal(view.instances() == obj.id, saved == obj.instance)
        assert view.boxes()[obj.id] == pytest.approx(obj.bbox)


def test_an_object_taken_away_is_gone_from_the_view(clients):
    scene, labels = Store(SAMPLES).load("test-s2-00001")
    scene_world = build_world(clients[0], scene, labels)
    gone, *rest = labels.object_ids
    view = observe(clients[1], scene, scene_world, rest)
    assert gone not in view.boxes() and set(view.boxes()) <= set(rest)
    before = observe(clients[1], scene, scene_world, labels.object_ids)
    changed = before.instances() == gone
    assert (view.depth_mm()[changed] != before.depth_mm()[changed]).mean() > 0.9


def test_a_scene_not_made_by_the_generator_cannot_be_looked_at_again(clients, tmp_path):
    import json

    shutil.copytree(SAMPLES / "test-s2-00001", tmp_path / "s")
    meta = json.loads((tmp_path / "s" / "scene.json").read_text())
    meta["generator"] = {}
    (tmp_path / "s" / "scene.json").write_text(json.dumps(meta))
    scene, labels = Store(tmp_path).load("s")
    scene_world = build_world(clients[0], scene, labels)
    with pytest.raises(PreviewUnavailable, match="generated scene"):
        observe(clients[1], scene, scene_world, labels.object_ids)


def _chosen_run(scene_world, choose) -> ArmRun:
    config = ArmConfig()
    return ArmRun(scene_world, [], {}, config, choose=choose,
                  plan=lambda w, i: analytic_plan(w, i, 2 * config.stroke_m))


def test_a_chooser_picks_each_object_from_the_world_as_it_is_then(clients):
    seen = []

    def top_first(run):  # the highest object still on the table, not tried yet
        left = [i for i in run.on_table() if i not in run.order]
        seen.append(sorted(run.on_table()))
        if not left:
            return None
        heights = {i: p.getBasePositionAndOrientation(run.world.object(i).body,
                                                      physicsClientId=run.client)[0][2]
                   for i in left}
        return max(left, key=heights.get)

    run = _chosen_run(two_box_stack(clients[0]), top_first)
    summary = run.run()
    assert run.order == [2, 1] and summary.safe
    assert seen == [[1, 2], [1]]  # asked before each pick, with the top box gone the second time


def test_a_chooser_that_gives_up_ends_the_run_unsafe(clients):
    run = _chosen_run(two_box_stack(clients[0]), lambda r: None if r.order else 2)
    summary = run.run()
    assert run.order == [2] and len(summary.outcomes) == 1 and summary.n_objects == 2
    assert not summary.safe


def test_the_benchmark_re_plans_with_the_bundled_models(tmp_path):
    for key in ("val-s1-00000", "val-s1-00003"):
        shutil.copytree(SAMPLES / key, tmp_path / key)
    replanner = partial(bench_replanner, max_opening=0.3)
    result = bench_sequence(tmp_path, "predicted", progress=False, replanner=replanner)
    assert result["replanned"] is True and result["overall"]["n"] == 2
    for scene in result["scenes"]:
        steps = scene["replans"]
        assert [s["chosen"] for s in steps] == scene["order"]
        assert [s["pick"] for s in steps] == list(range(1, len(steps) + 1))
        # each view shows one object fewer than the last (all were removed in these scenes)
        assert [s["on_table"] for s in steps] == list(range(scene["n_objects"], 0, -1))
        assert all(s["detections"] >= 1 for s in steps)
    again = bench_sequence(tmp_path, "predicted", progress=False, replanner=replanner)
    strip = lambda r: [(s["order"], s["safe"], [x["order"] for x in s["replans"]])
                       for s in r["scenes"]]
    assert strip(result) == strip(again)  # deterministic


def test_replan_needs_the_predicted_order(tmp_path):
    cli = Path(sys.executable).with_name("stacklens")
    out = subprocess.run([str(cli), "bench-sequence", "--data", str(tmp_path), "--order",
                          "labels", "--replan"], capture_output=True, text=True)
    assert out.returncode == 2 and "--replan" in out.stderr and "--order predicted" in out.stderr
