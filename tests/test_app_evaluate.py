"""The Evaluate tab against a real ViserServer: progress, summary and charts, worst scenes
first with filters, opening a scene with its diff, cancel, the per-scene cache after an edit,
another folder, and a folder that does not exist."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from app.evaluate_panel import ANY, CHOOSE
from app.evaluate_view import key_of_row
from app.model_panel import DIFF
from app.probe import ViserProbe
from app.server import StackLensApp
from scene_factory import make_box_scene


def _flip_first_relation(folder: Path) -> None:
    labels = json.loads((folder / "labels.json").read_text())
    r = labels["relations"][0]
    labels["relations"][0] = {"child": r["parent"], "parent": r["child"]}
    (folder / "labels.json").write_text(json.dumps(labels))


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("evaluate-tab")
    scenes = root / "scenes"
    make_box_scene(scenes, n_objects=3, scene_id="a-three")
    make_box_scene(scenes, n_objects=4, scene_id="b-four")
    _flip_first_relation(make_box_scene(scenes, n_objects=4, scene_id="c-flipped"))
    many = root / "many"
    first = make_box_scene(many, n_objects=3, scene_id="s-000")
    for k in range(1, 40):
        shutil.copytree(first, many / f"s-{k:03d}")
    return root


@pytest.fixture(scope="module")
def app(root: Path):
    stacklens = StackLensApp(root / "scenes", port=0)
    yield stacklens
    stacklens.stop()


@pytest.fixture
def tab(app: StackLensApp):
    before = app.newest_client_id()
    probe = ViserProbe(app.url)
    session = app.wait_for_session(newer_than=before)
    session.model.panel.detector.value = "GT boxes"
    session.model.panel.relations.value = "geometric"
    yield probe, session
    probe.close()


def test_evaluate_shows_metrics_charts_and_worst_scenes_first(tab):
    probe, session = tab
    start = len(probe.messages())
    result = session.evaluate.start().result(timeout=120)
    assert result is not None, session.evaluate.last_error
    assert result.metrics["n_images"] == 3 and not result.cancelled
    panel = session.evaluate.panel
    assert "| mAP | OR | OP | IA | Rel. |" in panel.summary.content
    assert panel.progress.value == 100.0
    probe.sync(session.client)  # everything sent so far has arrived
    plots = [m for m in probe.messages()[start:]
             if m.type == "GuiUpdateMessage" and "_plotly_json_str" in m.fields["updates"]]
    assert len(plots) >= 3  # IA by object count, AP per category, confusion
    rows = panel.scenes.options
    assert rows[0] == CHOOSE and key_of_row(rows[1]) == "c-flipped"  # the wrong scene first
    assert "reversed" in rows[1]
    assert session.evaluate.set_filter("reversed", ANY) == [rows[1]]
    assert session.evaluate.set_filter(ANY, "3") == [r for r in rows[1:] if "3 obj." in r]
    session.evaluate.set_filter(ANY, ANY)


def test_choosing_a_scene_opens_it_with_the_diff(tab):
    probe, session = tab
    session.evaluate.start().result(timeout=120)
    row = session.evaluate.panel.scenes.options[1]
    uuid = probe.gui_uuid("GuiDropdownMessage", "Open scene")
    probe.send_gui_value(uuid, row)  # as the user picks it in the browser
    probe.wait_for(lambda m: m.type == "ArrowMessage" and m.fields["name"] == "/model/diff/arrows",
                   timeout=60)
    assert session.current_key == "c-flipped"
    assert session.model.panel.mode.value == DIFF
    assert session.model.result.diff.counts["reversed"] >= 1


def test_second_run_uses_the_cache_and_an_edit_invalidates_only_its_scene(app, root, tab,
                                                                          monkeypatch):
    _, session = tab
    session.evaluate.start().result(timeout=120)
    catalog = app.models.catalog
    pipeline = app.models.pipelines.get(catalog.detector("GT boxes"), catalog.relation("geometric"))
    calls = []
    real = pipeline.predict

    def counting(scene, *args, **kwargs):
        calls.append(scene.id)
        return real(scene, *args, **kwargs)

    monkeypatch.setattr(pipeline, "predict", counting)
    assert session.evaluate.start().result(timeout=120) is not None
    assert calls == []  # every scene from the cache
    _flip_first_relation(root / "scenes" / "b-four")
    try:
        again = session.evaluate.start().result(timeout=120)
        assert calls == ["b-four"]
        assert {s.key for s in again.scenes if not s.correct} == {"b-four", "c-flipped"}
    finally:
        _flip_first_relation(root / "scenes" / "b-four")


def test_cancel_stops_the_evaluation(root, tab):
    _, session = tab
    ev = session.evaluate
    future = ev.start(root / "many")
    while not ev.progress_times or len(ev.progress_times) < 3:
        assert not future.done()
    ev.cancel()
    result = future.result(timeout=30)
    assert result.cancelled and 0 < result.metrics["n_images"] < 40
    assert "cancelled" in ev.panel.progress_text.content


def test_scenes_of_another_folder_are_evaluated_but_not_opened(root, tab):
    probe, session = tab
    result = session.evaluate.start(root / "many").result(timeout=120)
    assert result.metrics["n_images"] == 40 and result.metrics["IA"] == 1.0
    start = len(probe.messages())
    session.evaluate.open("s-000")
    note = probe.wait_for(lambda m: m.type == "NotificationShowMessage", start=start)
    assert "many" in note.fields["props"]["body"]
    assert session.current_key != "s-000"


def test_a_folder_that_does_not_exist_is_reported(root, tab):
    probe, session = tab
    start = len(probe.messages())
    assert session.evaluate.start(root / "nowhere").result(timeout=30) is None
    note = probe.wait_for(lambda m: m.type == "NotificationShowMessage", start=start)
    assert "nowhere" in note.fields["props"]["body"]
    assert session.evaluate.start().result(timeout=120) is not None  # still usable


def test_the_summary_names_the_scenes_not_evaluated_and_why():
    from app.evaluate_view import MAX_FAILURES_LISTED, failures_markdown
    from models.evaluate import SceneFailure

    assert failures_markdown([]) == []
    failures = [SceneFailure(f"bad_{k}", f"labels.json: line {k}: valid JSON (Expecting *value*)")
                for k in range(MAX_FAILURES_LISTED + 2)]
    lines = failures_markdown(failures)
    assert lines[1] == f"**Not evaluated ({MAX_FAILURES_LISTED + 2}):**"
    assert lines[2] == "- bad\\_0: labels.json: line 0: valid JSON (Expecting \\*value\\*)"
    assert len(lines) == 2 + MAX_FAILURES_LISTED + 1 and "and 2 more" in lines[-1]
    long = failures_markdown([SceneFailure("x", "y" * 500)])[2]
    assert len(long) < 200 and long.endswith("…")
