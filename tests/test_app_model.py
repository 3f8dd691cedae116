"""The Model tab against a real ViserServer, driven by the headless websocket client: running
models from the button, the drawn prediction, target highlighting, bad checkpoints, a model that
raises, a scene without depth, and two tabs running models at once."""
from __future__ import annotations

import json
import shutil
import threading
import time
import urllib.request
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from app.model_panel import RUN
from app.model_view import HIGHLIGHT
from app.probe import ViserProbe
from app.server import StackLensApp
from models.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from models.loading import bundled
from models.relations import RelationConfig, RelationNet
from scene_factory import make_box_scene


def _bad_checkpoints(folder: Path) -> None:
    folder.mkdir()
    (folder / "corrupt.pt").write_bytes(b"\x80\x02not a checkpoint at all")
    det = load_checkpoint(bundled("detector"))
    fewer = dict(det.config, categories=det.config["categories"][:3])  # weights for 14 classes
    save_checkpoint(folder / "three-classes.pt", replace(det, config=fewer))
    # A consistent head, but for 64-channel feature maps: no bundled detector makes those.
    config = RelationConfig(arch="vmrn", in_channels=64, depth_geometry=True)
    torch.manual_seed(0)
    head = RelationNet(config)
    save_checkpoint(folder / "narrow-head.pt",
                    Checkpoint("relations", config.to_dict(), head.state_dict(), {}))


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("model-tab")
    scenes = root / "scenes"
    make_box_scene(scenes, n_objects=4, scene_id="a-four")
    make_box_scene(scenes, n_objects=3, scene_id="b-three")
    flat = make_box_scene(scenes, n_objects=3, scene_id="c-no-depth")
    (flat / "depth.png").unlink()  # as a capture without depth (VMRD) has none
    flipped = make_box_scene(scenes, n_objects=4, scene_id="d-flipped")
    labels = json.loads((flipped / "labels.json").read_text())
    labels["relations"][0] = {"child": labels["relations"][0]["parent"],
                              "parent": labels["relations"][0]["child"]}
    (flipped / "labels.json").write_text(json.dumps(labels))
    shutil.copytree(flipped, scenes / "e-to-fix")
    shutil.copytree(flipped, scenes / "f-follow")
    for k in (1, 2):
        fresh = make_box_scene(scenes, n_objects=2 + k, scene_id=f"u-unlabelled-{k}")
        data = json.loads((fresh / "labels.json").read_text())
        data.update(status="unlabeled", relations=[])
        (fresh / "labels.json").write_text(json.dumps(data))
    _bad_checkpoints(root / "models")
    return root


@pytest.fixture(scope="module")
def app(root: Path):
    stacklens = StackLensApp(root / "scenes", port=0, models=root / "models")
    yield stacklens
    stacklens.stop()


def _choose(session, detector: str, relations: str) -> None:
    session.model.panel.detector.value = detector
    session.model.panel.relations.value = relations


def _markdown(probe: ViserProbe, text: str, start: int = 0, timeout: float = 30.0):
    return probe.wait_for(lambda m: text in str(m.fields.get("updates", {}).get("_markdown", ""))
                          or text in str(m.fields.get("props", {}).get("_markdown", "")),
                          start=start, timeout=timeout)


def _notification(probe: ViserProbe, start: int):
    return probe.wait_for(lambda m: m.type == "NotificationShowMessage", start=start,
                          timeout=30)


def test_catalog_offers_only_the_kinds_the_model_tab_runs(tmp_path: Path):
    from models.catalog import find_models
    from models.grasp_nets import GraspNetConfig, build_grasp_net

    config = GraspNetConfig(arch="ggcnn")
    save_checkpoint(tmp_path / "grasp-net.pt", Checkpoint(
        "grasps", config.to_dict(), build_grasp_net(config).state_dict(), {}))
    shutil.copy(bundled("trees"), tmp_path / "my-trees.pt")
    catalog = find_models(tmp_path)
    listed = [e.name for e in catalog.detectors + catalog.relations]
    assert "grasp-net.pt" not in listed  # it was offered as a relation head before
    assert [p for p in catalog.problems if "grasp-net.pt" in p] == [
        f"{tmp_path / 'grasp-net.pt'}: a 'grasps' checkpoint is neither an object model nor a "
        "relation head, so the Model tab does not offer it"]
    assert any(e.name == "my-trees.pt" and e.kind == "relations" for e in catalog.relations)


def test_catalog_lists_bundled_and_extra_models(app: StackLensApp):
    catalog = app.models.catalog
    assert [e.name for e in catalog.detectors][:3] == [
        "GT boxes", "depth segments + classifier (bundled)", "detector (bundled)"]
    assert {"GSAGED (bundled)", "GVMRN (bundled)", "VMRN (bundled)", "geometric"} <= \
        {e.name for e in catalog.relations}
    assert "three-classes.pt" in [e.name for e in catalog.detectors]
    assert "narrow-head.pt" in [e.name for e in catalog.relations]
    # the unreadable file is offered in both lists, and its problem is kept for the log
    assert "corrupt.pt" in [e.name for e in catalog.detectors]
    assert "corrupt.pt" in [e.name for e in catalog.relations]
    assert any("corrupt.pt" in p for p in catalog.problems)


def test_run_button_draws_the_prediction(tab):
    probe, session = tab
    _choose(session, "GT boxes", "geometric")
    uuid = probe.gui_uuid("GuiButtonMessage", RUN)
    start = len(probe.messages())
    probe.send_gui_value(uuid, True)  # a click, as the browser sends it
    order = _markdown(probe, "Predicted order:", start)
    assert "#" in str(order.fields)
    probe.wait_for(lambda m: m.type == "ArrowMessage" and m.fields["name"] == "/model/prediction/arrows",
                   start=start)
    probe.wait_for(lambda m: m.type == "LineSegmentsMessage"
                   and m.fields["name"] == "/model/prediction/boxes", start=start)
    result = session.model.result
    assert result.key == "a-four" and result.gt_boxes
    assert result.prediction.object_ids == [1, 2, 3, 4]
    _markdown(probe, "Stages:", start)
    assert {"relations", "graph", "total", "draw"} <= set(result.prediction.timings_ms)


def test_learned_head_with_the_bundled_detector(tab):
    probe, session = tab
    _choose(session, "detector (bundled)", "GSAGED (bundled)")
    result = session.model.run().result(timeout=60)
    assert result is not None, session.model.last_error
    assert not result.gt_boxes and result.detector == "detector (bundled)"
    assert session.model.panel.order.content.startswith("Predicted order:")
    assert {"features", "detection", "relations", "total"} <= set(result.prediction.timings_ms)


def test_score_threshold_slider_runs_again_with_fewer_detections(tab):
    _, session = tab
    session.show("a-four")
    _choose(session, "detector (bundled)", "geometric")
    session.model.panel.threshold.value = 0.05
    session.model.run().result(timeout=60)
    low = session.model.result.prediction
    session.model.panel.threshold.value = 0.9  # the slider's update runs the model again
    session.model._worker.submit(lambda: None).result(timeout=60)
    high = session.model.result.prediction
    assert high is not low and len(high.object_ids) <= len(low.object_ids)
    assert all(s > 0.9 for s in high.scores) and all(s > 0.05 for s in low.scores)
    session.model.panel.threshold.value = 0.5


def test_second_run_reuses_the_loaded_pipeline(app, tab):
    _, session = tab
    _choose(session, "GT boxes", "VMRN (bundled)")
    first = session.model.run().result(timeout=60)
    catalog = app.models.catalog
    assert app.models.pipelines.cached(catalog.detector("GT boxes"),
                                       catalog.relation("VMRN (bundled)"))
    second = session.model.run().result(timeout=60)
    assert first is not None and second is not None
    assert second.prediction.timings_ms["load"] < 50  # no checkpoint read the second time


def test_diff_against_wrong_labels_is_drawn_and_listed(tab):
    probe, session = tab
    session.show("d-flipped")
    _choose(session, "GT boxes", "geometric")
    start = len(probe.messages())
    result = session.model.run().result(timeout=60)
    diff = result.diff
    assert diff.counts["reversed"] >= 1 and not diff.correct
    assert diff.verdict in session.model.panel.status.content
    listing = session.model.panel.diff.content
    assert "**reversed**" in listing and "Order, step by step" in listing
    session.model.set_mode("Diff against the labels")
    arrows = probe.wait_for(lambda m: m.type == "ArrowMessage"
                            and m.fields["name"] == "/model/diff/arrows", start=start)
    probe.wait_for(lambda m: m.type == "SetSceneNodeVisibilityMessage"
                   and m.fields["name"] == "/model/diff" and m.fields["visible"], start=start)
    assert session.model.view is not None and len(session.model.diff_view.arrows) >= 1
    from app.diff_view import KIND_COLORS
    colors = {tuple(c) for c in session.model.diff_view.arrow_colors}
    assert KIND_COLORS["reversed"] in colors
    session.model.set_mode("Prediction")
    session.show("a-four")


def test_target_highlights_its_grasp_sequence(tab):
    _, session = tab
    _choose(session, "GT boxes", "geometric")
    result = session.model.run().result(timeout=60)
    pred = result.prediction
    target = pred.order[-1]  # the last object to grasp: everything above it comes first
    session.model.set_target(target)
    view = session.model.view
    assert view.sequence == tuple(pred.sequence_to(target)) and view.sequence[-1] == target
    lit = [tuple(c) == HIGHLIGHT for c in view.arrow_colors]
    on = set(view.sequence)
    assert lit == [r.child in on and r.parent in on for r in pred.graph.relations]
    assert "**To grasp" in session.model.panel.tree.content
    session.model.set_target(None)
    assert session.model.view.sequence == ()


@pytest.mark.parametrize("detector, relations, expected", [
    ("GT boxes", "corrupt.pt", "corrupt.pt"),
    ("three-classes.pt", "geometric", "three-classes.pt"),
    ("detector (bundled)", "narrow-head.pt", "64-channel"),
])
def test_bad_checkpoint_notifies_and_the_app_keeps_serving(app, tab, detector, relations,
                                                           expected):
    probe, session = tab
    _choose(session, detector, relations)
    start = len(probe.messages())
    assert session.model.run().result(timeout=60) is None
    note = _notification(probe, start)
    body = note.fields["props"]["body"]
    assert expected in body and "Traceback" not in body
    assert session.model.last_error == body
    with urllib.request.urlopen(app.url, timeout=5) as response:
        assert response.status == 200
    _choose(session, "GT boxes", "geometric")
    assert session.model.run().result(timeout=60) is not None  # the tab still works


def test_a_model_that_raises_is_reported(app, tab, monkeypatch):
    probe, session = tab
    _choose(session, "GT boxes", "geometric")
    catalog = app.models.catalog
    pipeline = app.models.pipelines.get(catalog.detector("GT boxes"), catalog.relation("geometric"))

    def broken(*args, **kwargs):
        raise RuntimeError("out of cheese")

    monkeypatch.setattr(pipeline, "predict", broken)
    start = len(probe.messages())
    assert session.model.run().result(timeout=60) is None
    note = _notification(probe, start)
    assert note.fields["props"]["title"] == "The model failed"
    assert "RuntimeError: out of cheese" in note.fields["props"]["body"]


def test_scene_without_depth_names_the_cause(tab):
    probe, session = tab
    session.show("c-no-depth")  # the 3D view cannot show it either; the model tab must say why
    _choose(session, "GT boxes", "geometric")
    start = len(probe.messages())
    assert session.model.run("c-no-depth").result(timeout=60) is None
    note = probe.wait_for(lambda m: m.type == "NotificationShowMessage"
                          and m.fields["props"]["title"] == "The model needs depth", start=start)
    assert "no depth image" in note.fields["props"]["body"]
    assert "c-no-depth" in note.fields["props"]["body"]


def test_switching_scene_drops_the_old_prediction_and_every_scene_reruns(tab):
    _, session = tab
    session.show("a-four")
    _choose(session, "GT boxes", "geometric")
    assert session.model.run().result(timeout=60).key == "a-four"
    session.show("b-three")
    assert session.model.result is None and session.model.panel.order.content == ""
    session.model.panel.every_scene.value = True
    try:
        session.show("a-four")
        session.model._worker.submit(lambda: None).result(timeout=60)  # the queued run is done
        assert session.model.result is not None and session.model.result.key == "a-four"
    finally:
        session.model.panel.every_scene.value = False


def test_two_tabs_run_models_at_once_without_mixing(app, tab):
    _, first = tab
    other_probe = ViserProbe(app.url)
    try:
        second = app.wait_for_session(newer_than=first.client.client_id)
        first.show("a-four")
        second.show("b-three")
        _choose(first, "GT boxes", "GSAGED (bundled)")
        _choose(second, "GT boxes", "geometric")
        futures = {}
        threads = [threading.Thread(target=lambda s=s: futures.setdefault(s, s.model.run()))
                   for s in (first, second)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        a, b = futures[first].result(timeout=60), futures[second].result(timeout=60)
        assert (a.key, a.relations, len(a.prediction.object_ids)) == ("a-four", "GSAGED (bundled)", 4)
        assert (b.key, b.relations, len(b.prediction.object_ids)) == ("b-three", "geometric", 3)
        assert first.model.result is a and second.model.result is b
    finally:
        other_probe.close()


def test_serve_rejects_a_models_path_that_is_not_a_folder(tmp_path, capsys):
    from app.cli import main

    assert main(["serve", "--models", str(tmp_path / "nope")]) == 2
    # the scene folder may also be given as the command's argument, but not twice over
    assert main(["serve", str(tmp_path / "a"), "--scenes", str(tmp_path / "b")]) == 2
    assert "not a folder" in capsys.readouterr().err


def _relations_on_disk(root: Path, key: str) -> set[tuple[int, int]]:
    data = json.loads((root / "scenes" / key / "labels.json").read_text())
    return {(r["child"], r["parent"]) for r in data["relations"]}


def test_accept_prediction_is_one_undoable_edit(root, tab):
    probe, session = tab
    session.show("e-to-fix")
    _choose(session, "GT boxes", "geometric")
    result = session.model.run().result(timeout=60)
    before = _relations_on_disk(root, "e-to-fix")
    predicted = {(r.child, r.parent) for r in result.prediction.graph.relations}
    assert before != predicted and not result.diff.correct
    uuid = probe.gui_uuid("GuiButtonGroupMessage", "Labels")
    start = len(probe.messages())
    probe.send_gui_value(uuid, "Accept prediction")  # the click, as the browser sends it
    probe.wait_for(lambda m: m.type == "NotificationShowMessage"
                   and m.fields["props"]["title"] == "Labels updated", start=start)
    assert _relations_on_disk(root, "e-to-fix") == predicted
    assert session.model.result.diff.correct  # the diff is redone against the new labels
    editor = session.editors.get("e-to-fix")
    assert editor.undo_description.startswith("accept the prediction")
    assert session.assist.undo()
    assert _relations_on_disk(root, "e-to-fix") == before
    assert not session.model.result.diff.correct


def test_accept_this_edge_fixes_one_pair(root, tab):
    _, session = tab
    session.show("e-to-fix")
    _choose(session, "GT boxes", "geometric")
    session.model.run().result(timeout=60)
    wrong = [text for text in session.assist.pairs if text.endswith("— reversed")]
    assert wrong, list(session.assist.pairs)
    session.assist.panel.pair.value = wrong[0]
    before = session.model.result.diff.counts["reversed"]
    assert session.assist.accept_edge()
    assert session.model.result.diff.counts["reversed"] == before - 1
    session.assist.undo()


def test_pair_heatmap_from_the_button(tab):
    probe, session = tab
    session.show("a-four")
    _choose(session, "GT boxes", "VMRN (bundled)")
    session.model.run().result(timeout=60)
    session.assist.panel.pair.value = next(iter(session.assist.pairs))
    uuid = probe.gui_uuid("GuiButtonGroupMessage", "Pair actions")
    start = len(probe.messages())
    probe.send_gui_value(uuid, "Show heatmap")
    _markdown(probe, "what the head looked at", start, timeout=60)
    heat = session.assist.heatmap
    assert heat is not None and heat.heatmap.shape == (480, 640)


@pytest.mark.parametrize("detector", ["GT boxes", "depth segments + classifier (bundled)"])
def test_the_trees_reading_of_a_pair_from_the_button(tab, detector):
    """The default relation stage, the trees, looks at no pixels: the button shows what they
    read (their 3D descriptors, in cm) beside the pair's union crop, not a heat map."""
    probe, session = tab
    session.show("a-four")
    assert session.model.panel.relations.value == "trees on 3D descriptors (bundled)"  # default
    _choose(session, detector, "trees on 3D descriptors (bundled)")
    result = session.model.run().result(timeout=60)
    assert result is not None, session.model.last_error
    session.assist.panel.pair.value = next(iter(session.assist.pairs))
    uuid = probe.gui_uuid("GuiButtonGroupMessage", "Pair actions")
    start = len(probe.messages())
    probe.send_gui_value(uuid, "Show heatmap")
    text = _markdown(probe, "what they read", start, timeout=60)
    assert "closest points" in str(text.fields) and " cm " in str(text.fields)
    assert session.assist.heatmap is None and session.assist.evidence is not None
    # labelled masks for GT boxes, the segments' own masks for the depth segments
    lines = session.assist.evidence.lines
    assert "points from the objects' masks" in lines
    # the bundled trees read the two objects' categories too, and say so last
    assert lines[-1].startswith("categories read: ") and "categories read" in str(text.fields)


def test_heatmap_of_the_geometric_baseline_says_why_not(tab):
    probe, session = tab
    session.show("a-four")
    _choose(session, "GT boxes", "geometric")
    session.model.run().result(timeout=60)
    start = len(probe.messages())
    assert session.assist.show_heatmap(next(iter(session.assist.pairs.values()))).result(60) is None
    note = _notification(probe, start)
    assert "learned relation head" in note.fields["props"]["body"]


def test_most_uncertain_first_ranks_the_unlabelled_scenes(tab):
    _, session = tab
    _choose(session, "detector (bundled)", "GSAGED (bundled)")
    ranking = session.assist.rank_uncertain().result(timeout=120)
    assert [k for k, _ in ranking] and {k for k, _ in ranking} == {"u-unlabelled-1",
                                                                   "u-unlabelled-2"}
    entropies = [h for _, h in ranking]
    assert entropies == sorted(entropies, reverse=True)
    rows = session.assist.panel.uncertain.options
    assert rows[1].startswith(ranking[0][0])


def _wait_until(condition, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_diff_follows_label_edits_made_in_another_tab(app, root, tab):
    """An edit and an undo made in another browser tab's Annotate tab, through the scene's
    shared editor, redraw this tab's diff without running the model again."""
    probe, session = tab
    session.show("f-follow")
    _choose(session, "GT boxes", "geometric")
    result = session.model.run().result(timeout=60)
    reversed_before = result.diff.counts["reversed"]
    assert reversed_before >= 1
    wrong = json.loads((root / "scenes" / "f-follow" / "labels.json").read_text())["relations"][0]

    before = app.newest_client_id()
    other = ViserProbe(app.url)
    try:
        other_session = app.wait_for_session(newer_than=before, timeout=30)
        other_session.show("f-follow")
        annotate = other_session.annotate
        start = len(probe.messages())
        annotate.select_relation(wrong["child"], wrong["parent"])
        annotate.flip_selected()  # the labelled edge now agrees with the prediction
        _wait_until(lambda: session.model.result.diff.counts["reversed"] == reversed_before - 1)
        assert session.model.result.prediction is result.prediction  # no new run
        _markdown(probe, session.model.result.diff.verdict, start)  # reached the browser
        annotate.undo()  # Ctrl+Z in the other tab
        _wait_until(lambda: session.model.result.diff.counts["reversed"] == reversed_before)
        assert session.model.result.labels.relations == result.labels.relations
    finally:
        other.close()


def test_most_uncertain_first_shows_progress_and_cancel_stops_it(app, tab, monkeypatch):
    probe, session = tab
    _choose(session, "detector (bundled)", "GSAGED (bundled)")
    assist = session.assist
    ranking = assist.rank_uncertain().result(timeout=120)  # a full ranking: progress to 100 %
    assert len(ranking) == 2 and not assist.ranking_cancelled
    assert assist.panel.uncertain_progress.value == 100.0
    assert len(assist.ranking_progress_times) == 3  # 0 / 2, 1 / 2, 2 / 2

    catalog = app.models.catalog
    pipeline = app.models.pipelines.get(catalog.detector("detector (bundled)"),
                                        catalog.relation("GSAGED (bundled)"))
    real_predict = pipeline.predict
    uuid = probe.gui_uuid("GuiButtonGroupMessage", "Ranking")

    def predict_then_cancel(*args, **kwargs):
        # While the first scene is being scored, the user presses Cancel in the browser.
        if not assist._cancel_ranking.is_set():
            probe.send_gui_value(uuid, "Cancel")
            _wait_until(assist._cancel_ranking.is_set)
        return real_predict(*args, **kwargs)

    monkeypatch.setattr(pipeline, "predict", predict_then_cancel)
    start = len(probe.messages())
    probe.send_gui_value(uuid, "Most uncertain first")  # the click that starts it
    _markdown(probe, "cancelled after 1 of 2", start, timeout=120)
    assert assist.ranking_cancelled and len(assist.ranking) == 1
    assert assist.panel.uncertain_progress.value == 50.0
    assert assist.panel.uncertain.options[1].startswith(assist.ranking[0][0])


def test_the_stages_line_keeps_the_pipeline_order_and_ends_with_the_whole_total():
    from app.model_view import timings_line

    line = timings_line({"load": 3.0, "total": 120.0, "relations": 9.0, "detection": 100.0,
                         "3d": 40.0, "features": 0.4})
    assert line == ("features 0 ms · detection 100 ms · relations 9 ms · model 120 ms · load 3 ms"
                    " · 3d 40 ms · total 163 ms")
    assert timings_line({"detection": 5.0, "draw": 2.0}) == "detection 5 ms · draw 2 ms"
    # drawing is the app's, outside the pipeline's total: it is added to the whole
    assert timings_line({"graph": 1.0, "total": 10.0, "draw": 4.0}) == (
        "graph 1 ms · model 10 ms · draw 4 ms · total 14 ms")


def test_predicted_objects_take_the_labels_numbers_where_they_match():
    """One numbering in the Model tab: a matched detection is named by its labelled object's
    number (as in the Annotate tab and the diff), an unmatched one by its own, marked."""
    from app.model_view import PredictedObject, names, numbered_by_labels

    objects = (PredictedObject(0, 1, "can", 0.9, None, None),
               PredictedObject(1, 2, "box", 0.8, None, None))
    assert [o.name for o in objects] == ["can #1", "box #2"]  # no labels: own numbers
    from types import SimpleNamespace

    named = numbered_by_labels(objects, SimpleNamespace(label_of={1: 5}))  # a SceneDiff's
    assert names(named) == {1: "can #5", 2: "box (det #2)"}
    assert [o.id for o in named] == [1, 2]  # ids stay the prediction's
    assert numbered_by_labels(named, None) == objects  # the labels went away


def test_diff_marks_sit_apart_from_the_scenes_own_labels(tmp_path: Path):
    """A misnamed detection is both a missed object and an unmatched detection at one spot:
    their marks are anchored on opposite sides, away from the scene label to the right."""
    import numpy as np

    from annotator import RelationGraph, Store
    from app.diff_view import build_diff_view
    from app.model_view import numbered_by_labels, predicted_objects
    from app.scene_view import build_scene_view
    from models.diff import diff_prediction
    from models.pipeline import Prediction, _height_tie_break

    make_box_scene(tmp_path, n_objects=3, scene_id="x")
    scene, labels = Store(tmp_path).load("x")
    view = build_scene_view("x", scene, labels)
    boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64)
    ids = [1, 2, 3]
    graph = RelationGraph(ids, [], _height_tie_break(ids, boxes))
    R = graph.pair_labels()
    categories = ["ball"] + [o.category for o in labels.objects[1:]]  # the first misnamed
    pred = Prediction(boxes, np.ones(3), categories, ids, np.eye(3)[np.clip(R - 1, 0, 2)], R,
                      graph, graph.manipulation_order())
    diff = diff_prediction(labels, pred)
    objects = numbered_by_labels(predicted_objects(pred, view, scene.depth_m(), scene.camera,
                                                   False), diff)
    marks = build_diff_view(diff, labels, objects, view, scene.camera).labels
    anchors = {text.split()[0]: anchor for text, _, anchor in marks}
    assert anchors == {"missed": "bottom-right", "unmatched": "top-right"}
    assert objects[0].name == "ball (det #1)" and objects[1].label == labels.objects[1].id
