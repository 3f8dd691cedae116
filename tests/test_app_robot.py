"""The Robot tab through the app state layer: a real ViserServer, a headless websocket client
(app.probe), and the tab's RobotController driven as its buttons drive it."""
from __future__ import annotations

import shutil
from contextlib import contextmanager
from pathlib import Path

import pytest

from app.server import StackLensApp
from scene_factory import make_box_scene

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("robot-scenes")
    shutil.copytree(SAMPLES / "val-s1-00000", root / "a-generated")  # 2 objects, rebuilt
    make_box_scene(root, n_objects=3, scene_id="b-boxes")  # bodies from depth points
    nodepth = make_box_scene(root, n_objects=3, scene_id="c-no-depth")
    (nodepth / "depth.png").unlink()
    return root


@pytest.fixture(scope="module")
def app(scenes: Path):
    stacklens = StackLensApp(scenes, port=0)
    yield stacklens
    stacklens.stop()


def _fast(robot) -> None:
    robot.options.speed = 50.0  # pacing off: the test waits for results, not for real time


@contextmanager
def _generated_scene_with(tab, **options):
    """The rebuilt sample scene shown, fast, with Robot-tab ``options`` (order, grasps) set
    for the block and restored after it."""
    _, session = tab
    session.show("a-generated")
    robot = session.robot
    _fast(robot)
    before = {k: getattr(robot.options, k) for k in options}
    for k, v in options.items():
        setattr(robot.options, k, v)
    try:
        yield robot
    finally:
        for k, v in before.items():
            setattr(robot.options, k, v)
        session.show("a-generated")


def test_reset_draws_the_arm_and_the_objects(tab):
    probe, session = tab
    robot = session.robot
    start = len(probe.messages())
    assert robot.reset() and robot.state == "ready"
    probe.sync(session.client)
    names = {m.fields.get("name") for m in probe.messages()[start:]}
    assert any(n and n.startswith("/robot/base/panda") for n in names)  # the URDF's links
    assert {"/robot/objects/1", "/robot/objects/2", "/robot/table"} <= names
    table = next(m for m in probe.messages()[start:] if m.fields.get("name") == "/robot/table")
    assert table.fields["props"]["dimensions"] == pytest.approx((0.8, 0.8, 0.05))
    assert session.layers.node("points").visible is False  # captured points hidden meanwhile
    assert session.model._under_preview  # and the Model tab's prediction, if one is drawn
    # the Annotate tab's click targets and the 3D-shape layers, by their roots
    assert [(r.name, r.visible) for r in session._preview_hides] == [("/annotate", False),
                                                                      ("/shape", False)]


def test_step_runs_one_pick_then_pauses(tab):
    probe, session = tab
    robot = session.robot
    _fast(robot)
    robot.reset()
    robot.step()
    assert robot.wait() == "paused"
    assert len(robot.outcomes) == 1 and robot.outcomes[0].object_id == robot.run.order[0]
    assert "1." in robot.panel.steps.content
    robot.play()
    assert robot.wait() == "done"
    assert len(robot.outcomes) == len(robot.run.order) == 2
    summary = robot.run.summary
    verdict = "safe sequence" if summary.safe else "not safe"
    assert verdict in robot.panel.summary.content  # the running summary, final
    assert f"removed {summary.objects_removed}/2" in robot.panel.summary.content
    assert robot.panel.timeline.disabled is False
    n = len(robot.recording)
    assert robot.panel.timeline.max == n - 1


def test_scrub_and_reset(tab):
    probe, session = tab
    robot = session.robot
    _fast(robot)
    robot.reset()
    robot.play()
    assert robot.wait() == "done"
    start = len(probe.messages())
    robot.scrub(0)
    probe.sync(session.client)
    assert any(m.type == "SetPositionMessage" and m.fields["name"].startswith("/robot/objects")
               for m in probe.messages()[start:])
    assert "t = 0.0 s" in robot.panel.status.content
    assert robot.reset() and robot.state == "ready" and robot.outcomes == []
    assert robot.panel.timeline.disabled


def test_pause_stops_the_thread(tab):
    _, session = tab
    robot = session.robot
    robot.options.speed = 1.0
    robot.reset()
    robot.play()
    robot.pause()
    assert robot.state == "paused" and not robot.outcomes[1:]
    t = robot.recording[-1].t
    assert robot.wait(1) == "paused" and robot.recording[-1].t == t  # nothing runs on


def test_scene_from_depth_points_is_previewed(tab):
    _, session = tab
    assert session.show("b-boxes")
    robot = session.robot
    _fast(robot)
    robot.play()
    assert robot.wait() == "done"
    assert robot.run.world.origin == "observed points"
    assert len(robot.outcomes) == 3


def test_scene_without_depth_says_why(tab):
    _, session = tab
    session.show("c-no-depth")  # the scene view itself reports the missing depth
    robot = session.robot
    robot.key = "c-no-depth"
    assert not robot.reset()
    assert robot.state == "error" and "depth" in robot.panel.status.content
    assert "Traceback" not in robot.panel.status.content


def test_finished_run_downloads_as_viser_and_gif(tab):
    _, session = tab
    session.show("a-generated")
    robot = session.robot
    _fast(robot)
    robot.reset()
    robot.play()
    assert robot.wait() == "done"
    assert robot.panel.save_viser.disabled is False and robot.panel.save_gif.disabled is False
    recording = robot.viser_recording()
    assert len(recording) > 10_000  # the Panda's meshes and the poses of every frame
    gif = robot.gif()
    assert gif[:6] == b"GIF89a"


def test_predicted_grasps_from_the_grasp_network(tab):
    """Grasps "Grasp networks": the bundled ensemble's rectangles become the arm's first
    choice per object (each rehearsed; one that fails falls back to an analytic grasp)."""
    from app.robot_panel import GRASP_LABELS

    label = "Grasp networks (GR-ConvNet + GG-CNN)"
    with _generated_scene_with(tab, grasps=GRASP_LABELS[label]) as robot:
        assert robot.reset(), robot.panel.status.content
        assert any(g.source == "predicted" for g in robot.run.grasps.values())
        robot.play()
        assert robot.wait() == "done"
        assert len(robot.outcomes) == 2
        assert all(o.grasp is not None for o in robot.outcomes)


def test_replanned_order_looks_again_before_each_pick(tab):
    """Order "Model, re-planned after each pick": before every pick the bundled models see
    what is left on the table, and each pick's line says what they found."""
    from app.robot_panel import ORDER_LABELS

    with _generated_scene_with(tab, order=ORDER_LABELS["Model, re-planned after each pick"]) \
            as robot:
        assert robot.reset(), robot.panel.status.content
        assert robot.run.order == [] and "looks again" in robot.panel.status.content
        robot.play()
        assert robot.wait() == "done"
        steps = robot._chooser.steps
        assert [s.chosen for s in steps] == robot.run.order and len(robot.outcomes) == 2
        assert [s.on_table for s in steps] == [2, 1]
        assert robot.panel.steps.content.count("looked again") == 2
        robot.set_scene("b-boxes")  # depth points only: the camera cannot look again
        assert not robot.reset() and "generated scene" in robot.panel.status.content


def test_the_models_prediction_hides_while_the_arm_preview_is_shown(tab):
    """The Model tab's boxes and labels would float where the arm took objects away."""
    _, session = tab
    session.show("a-generated")
    model = session.model
    model.panel.detector.value = "GT boxes"
    model.panel.relations.value = "geometric"
    assert model.run().result(timeout=120) is not None
    root = model._nodes[0]
    assert root.visible
    assert session.robot.reset()
    assert not model._nodes[0].visible
    model.panel.show.value = True  # ticking "Show" during the preview keeps it hidden
    model._set_visible(True)
    assert not model._nodes[0].visible
    session.robot.set_scene("a-generated")  # the preview goes: the prediction comes back
    assert model._nodes and model._nodes[0].visible
    assert all(r.visible for r in session._preview_hides)
