"""The app against a real ViserServer, driven by a headless websocket client (app.probe):
scene switching, bad scenes (notification, server keeps serving), GUI events, layer toggles."""
from __future__ import annotations

import json
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from annotator.images import write_png_atomic
from app.probe import ViserProbe
from app.server import StackLensApp, serve
from app.scenes_panel import NEXT
from scene_factory import make_box_scene


def _break(folder: Path, how: str) -> str:
    """Damage a scene folder; returns the file name the error message must mention."""
    if how == "missing-rgb":
        (folder / "rgb.png").unlink()
        return "rgb.png"
    if how == "corrupt-json":
        (folder / "labels.json").write_text('{"schema": "stacklens.labels/1", "objects": [')
        return "labels.json"
    if how == "cycle":
        data = json.loads((folder / "labels.json").read_text())
        data["relations"] = [{"child": 1, "parent": 2}, {"child": 2, "parent": 1}]
        (folder / "labels.json").write_text(json.dumps(data))
        return "labels.json"
    if how == "wrong-size":
        write_png_atomic(folder / "depth.png", np.full((240, 320), 800, np.uint16))
        return "depth.png"
    raise ValueError(how)


BAD = ("missing-rgb", "corrupt-json", "cycle", "wrong-size")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scenes")
    make_box_scene(root, n_objects=3, scene_id="a-three")
    make_box_scene(root, n_objects=4, scene_id="b-four")
    for how in BAD:
        _break(make_box_scene(root, n_objects=3, scene_id=f"bad-{how}"), how)
    return root


@pytest.fixture(scope="module")
def app(scenes: Path):
    stacklens = StackLensApp(scenes, port=0)
    yield stacklens
    stacklens.stop()


def _wait_for_markdown(probe: ViserProbe, text: str, start: int = 0):
    """The first GUI update from ``start`` on whose markdown contains ``text``."""
    return probe.wait_for(lambda m: m.type == "GuiUpdateMessage"
                          and text in str(m.fields["updates"].get("_markdown", "")), start=start)


def _alive(app: StackLensApp) -> bool:
    with urllib.request.urlopen(app.url, timeout=5) as response:
        return response.status == 200


def test_binds_localhost_and_serves_the_page(app: StackLensApp):
    assert app.host == "127.0.0.1"
    assert _alive(app)


def test_tab_opens_on_the_first_scene(tab):
    probe, session = tab
    assert session.current_key == "a-three" and session.last_error is None
    probe.wait_for(lambda m: m.type == "PointCloudMessage")
    probe.wait_for(lambda m: m.type == "ArrowMessage")
    probe.wait_for(lambda m: m.type == "CameraFrustumMessage")
    probe.wait_for(lambda m: m.type == "GuiDropdownMessage"
                   and m.fields["props"]["label"] == "Scene")


def test_switching_scenes_sends_the_new_scene(tab):
    probe, session = tab
    start = len(probe.messages())
    assert session.show("b-four")
    probe.wait_for(lambda m: m.type == "PointCloudMessage", start=start)
    info = _wait_for_markdown(probe, "b-four", start)
    assert "objects: 4" in info.fields["updates"]["_markdown"]
    assert not session.step(1)  # the next key is a bad scene…
    assert session.current_key == "bad-corrupt-json"  # …which is still the selected one
    assert session.step(-1) and session.current_key == "b-four"


@pytest.mark.parametrize("how", BAD)
def test_bad_scene_notifies_and_the_server_keeps_serving(app, tab, how):
    probe, session = tab
    start = len(probe.messages())
    assert not session.show(f"bad-{how}")
    expected_file = {"missing-rgb": "rgb.png", "corrupt-json": "labels.json",
                     "cycle": "labels.json", "wrong-size": "depth.png"}[how]
    assert session.last_error is not None and expected_file in session.last_error
    note = probe.wait_for(lambda m: m.type == "NotificationShowMessage", start=start)
    assert note.fields["props"]["body"] == session.last_error
    assert "Traceback" not in note.fields["props"]["body"]
    _wait_for_markdown(probe, "Cannot show scene", start)
    assert session.layers.view is None  # the previous scene's nodes are gone
    # the arm preview refuses it too, naming the file (a missing rgb.png once let it run
    # from scene.json alone, under a scene the app said it could not show)
    assert not session.robot.reset()
    assert "Cannot preview this scene" in session.robot.message
    assert expected_file in session.robot.message
    # …and the server still serves: the same tab can show a good scene, the page loads.
    assert session.show("a-three")
    assert _alive(app)


def test_a_bad_scene_leaves_nothing_of_the_scene_before_it(tab):
    """Annotate tab, hand-drawn grasps in 3D and the arm preview all drop the previous
    scene; ▶ Play says why the bad one cannot be previewed."""
    from annotator import Grasp

    probe, session = tab
    assert session.show("a-three")
    p = session.annotate
    obj = p.editor.labels.objects[0]
    x1, y1, x2, y2 = obj.bbox
    p.add_grasp(obj.id, Grasp((x1 + x2) / 2, (y1 + y2) / 2, 20.0, 8.0, 0.0))
    p._guard(lambda: p.set_status("returned", ""))  # a refusal: its warning shows
    assert p.last_error and not p.undo_button.disabled
    start = len(probe.messages())
    assert not session.show("bad-corrupt-json")
    probe.wait_for(lambda m: m.type == "RemoveSceneNodeMessage"
                   and m.fields.get("name") == "/annotate/grasps", start=start)
    assert p.editor is None and p.objects.content == "" and p.last_error is None
    assert "No scene is open" in p.status.content and p.undo_button.disabled
    assert list(p.object_dropdown.options) == ["(none)"]
    assert session.robot.key == "bad-corrupt-json"
    assert not session.robot.reset()
    assert "Cannot preview this scene" in session.robot.message
    assert "labels.json" in session.robot.message
    assert session.show("a-three")
    session.annotate.undo()  # the grasp on a-three goes again


def test_rescan_updates_the_scene_counts(scenes, tab):
    import shutil

    _, session = tab
    total = session.editors.statuses.progress()[1]
    extra = make_box_scene(scenes, n_objects=3, scene_id="d-rescanned")
    try:
        session.rescan()
        assert f"of {total + 1}**" in session.workflow.progress.content
    finally:
        shutil.rmtree(extra)
        session.rescan()
    assert f"of {total}**" in session.workflow.progress.content


def test_cycle_message_names_the_cycle(tab):
    _, session = tab
    session.show("bad-cycle")
    assert "cycle" in session.last_error


def test_scene_removed_after_listing(app, scenes, tab):
    _, session = tab
    doomed = make_box_scene(scenes, n_objects=3, scene_id="c-doomed")
    session.rescan()
    (doomed / "scene.json").unlink()
    assert not session.show("c-doomed")
    assert "scene.json" in session.last_error
    session.rescan()
    assert "c-doomed" not in session.scenes.dropdown.options


def test_dropdown_choice_from_the_browser_switches_scene(tab):
    probe, session = tab
    uuid = probe.gui_uuid("GuiDropdownMessage", "Scene")
    start = len(probe.messages())
    probe.send_gui_value(uuid, "b-four")
    _wait_for_markdown(probe, "b-four", start)
    assert session.current_key == "b-four"


def test_next_button_from_the_browser(tab):
    probe, session = tab
    session.show("a-three")
    uuid = probe.gui_uuid("GuiButtonGroupMessage", "Browse")
    start = len(probe.messages())
    probe.send_gui_value(uuid, NEXT)
    _wait_for_markdown(probe, "b-four", start)
    assert session.current_key == "b-four"


def test_layer_checkbox_from_the_browser_toggles_visibility(tab):
    probe, session = tab
    session.show("a-three")
    probe.sync(session.client)  # the switch has fully arrived
    uuid = probe.gui_uuid("GuiCheckboxMessage", "Arrows")
    start = len(probe.messages())
    probe.send_gui_value(uuid, False)
    probe.wait_for(lambda m: m.type == "SetSceneNodeVisibilityMessage"
                   and m.fields["name"] == "/scene/arrows" and not m.fields["visible"],
                   start=start)
    probe.sync(session.client)
    assert not session.layers.state.arrows
    assert not any(m.type == "ArrowMessage" for m in probe.messages()[start:])  # not resent
    session.set_layer("arrows", True)


def test_each_tab_has_its_own_layers(app, tab):
    probe, session = tab
    other_probe = ViserProbe(app.url)
    try:
        other = app.wait_for_session(newer_than=session.client.client_id)
        assert other is not session
        session.set_layer("points", False)
        assert other.layers.state.points and other.layers.node("points").visible
        session.set_layer("points", True)
    finally:
        other_probe.close()


def test_concurrent_requests_leave_a_consistent_tab(tab):
    probe, session = tab
    errors: list[BaseException] = []

    def click(delta: int) -> None:
        try:
            for _ in range(5):
                session.step(delta)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=click, args=(d,)) for d in (1, -1, 1, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors
    assert session.current_key in session.store.keys()
    assert session.scenes.dropdown.value == session.current_key


def test_serve_returns_a_running_app_when_not_blocking(scenes: Path, capsys):
    stacklens = serve(scenes, port=0, block=False)
    try:
        assert "http://127.0.0.1:" in capsys.readouterr().out
        assert _alive(stacklens)
    finally:
        stacklens.stop()


def test_empty_folder(tmp_path: Path):
    stacklens = StackLensApp(tmp_path, port=0)
    probe = ViserProbe(stacklens.url)
    try:
        session = stacklens.wait_for_session()
        assert session.current_key is None
        _wait_for_markdown(probe, "No scenes")
        assert not session.step(1)
    finally:
        probe.close()
        stacklens.stop()


def test_serve_defaults_to_the_bundled_sample_scenes():
    import sample_scenes

    stacklens = serve(port=0, block=False)
    try:
        assert stacklens.store.root == sample_scenes.path()
        assert stacklens.host == "127.0.0.1"
    finally:
        stacklens.stop()
