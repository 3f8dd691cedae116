"""The Annotate tab against a real ViserServer with headless probe clients: click-to-relate,
refusals, undo/redo, two tabs on one scene, external changes, objects and grasps."""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from annotator import Relation, load_labels, save_labels, edits
from app.probe import ViserProbe
from app.server import StackLensApp
from scene_factory import make_box_scene


@pytest.fixture
def app(tmp_path: Path):
    root = tmp_path / "scenes"
    make_box_scene(root, n_objects=4, scene_id="a-four")
    folder = make_box_scene(root, n_objects=4, scene_id="b-bare")
    save_labels(folder, type(load_labels(folder))())  # an unlabelled capture: no objects …
    (folder / "instances.png").unlink()  # … and no masks
    stacklens = StackLensApp(root, port=0, user="ana")
    yield stacklens
    stacklens.stop()


def _tab(app: StackLensApp):
    before = app.newest_client_id()
    probe = ViserProbe(app.url)
    return probe, app.wait_for_session(newer_than=before)


def _wait(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.01)
    raise AssertionError("condition not reached")


def test_click_child_then_parent_updates_order_and_other_tab(app: StackLensApp):
    probe_a, a = _tab(app)
    probe_b, b = _tab(app)
    try:
        folder = app.store.scene_dir("a-four")
        assert a.annotate.editor is b.annotate.editor  # one editor per scene, shared
        a.annotate.click_object(4)  # the block beside the tower …
        a.annotate.click_object(3)  # … rests on the top box
        labels = load_labels(folder)
        assert Relation(4, 3) in labels.relations and labels.updated_by == "ana"
        assert "block (#4)" in a.scenes.order.content.split("→")[0]
        # the Scenes card's counts follow the edit too
        n = len(load_labels(folder).relations)
        assert f"relations: {n} · status:" in a.scenes.info.content
        _wait(lambda: b.annotate.drawn_version == a.annotate.editor.version)
        assert "block #4** rests on #3" in b.annotate.objects.content
        # a cycle is refused with the objects named, nothing saved
        a.annotate.click_object(1)
        a.annotate._guard(lambda: a.annotate.click_object(4))  # as the UI calls it
        assert "box #1 cannot rest on block #4" in a.annotate.last_error
        assert load_labels(folder).relations == labels.relations
        # undo from the other tab, redo from the first
        b.annotate.undo()
        assert Relation(4, 3) not in load_labels(folder).relations
        _wait(lambda: a.annotate.drawn_version == a.annotate.editor.version)
        a.annotate.redo()
        assert Relation(4, 3) in load_labels(folder).relations
        # select the arrow, flip it, delete it
        a.annotate.select_relation(4, 3)
        a.annotate._guard(a.annotate.flip_selected)  # as the UI calls it
        assert Relation(3, 4) in load_labels(folder).relations
        # the flipped relation is the selected one, and the prompt says so; the cycle
        # warning from before went with the action that succeeded
        assert a.annotate.selection.relation == (3, 4)
        assert "selected" in a.annotate.prompt.content and "⚠" not in a.annotate.prompt.content
        assert a.annotate.last_error is None
        start = len(probe_a.messages())
        a.annotate.delete_selected()
        assert Relation(3, 4) not in load_labels(folder).relations
        # said out loud (its X key also works from another tab, where nothing shows the
        # selection), with the way back
        note = probe_a.wait_for(lambda m: m.type == "NotificationShowMessage", start=start)
        names = {o.id: f"{o.category} #{o.id}" for o in load_labels(folder).objects}
        assert note.fields["props"]["body"] == (f"Deleted: {names[3]} rests on {names[4]}. "
                                                "Undo (Ctrl+Z) brings it back.")
        # a refusal, then an edit that goes through (Clear relations): the warning goes too
        a.annotate.select_object(a.annotate.editor.labels.relations[0].child)
        a.annotate._guard(a.annotate.flip_selected)  # an object is selected, no relation
        assert "⚠ select a relation first" in a.annotate.prompt.content
        a.annotate._guard(a.annotate.clear_selected)  # as the UI calls it
        assert "⚠" not in a.annotate.prompt.content and a.annotate.last_error is None
    finally:
        probe_a.close(), probe_b.close()


def test_one_child_on_two_parents_by_shift_click(app: StackLensApp):
    probe, tab = _tab(app)
    try:
        p = tab.annotate
        p.click_object(4)
        p.click_object(1, extra=True)
        p.click_object(2)
        labels = load_labels(app.store.scene_dir("a-four"))
        assert {Relation(4, 1), Relation(4, 2)} <= set(labels.relations)
        p.undo()  # one action, one undo step
        assert Relation(4, 1) not in load_labels(app.store.scene_dir("a-four")).relations
    finally:
        probe.close()


def test_the_object_lists_name_objects_as_everywhere_and_pick_them(app: StackLensApp):
    """*Object* and *Rests on* list "box #3"; a pick from the browser selects / relates."""
    from app.annotate_panel import _dropdown_id

    assert _dropdown_id("box #3") == 3 and _dropdown_id("toy car #12") == 12
    assert _dropdown_id("(none)") is None and _dropdown_id("box") is None
    probe, tab = _tab(app)
    try:
        p = tab.annotate
        labels = p.editor.labels
        first, second = labels.objects[0], labels.objects[1]
        name = f"{first.category} #{first.id}"
        assert name in p.object_dropdown.options
        probe.send_gui_value(p.object_dropdown._impl.uuid, name)  # (3D shape also has one)
        _wait(lambda: p.selection.object == first.id)
        assert f"{second.category} #{second.id}" in p.parent_dropdown.options
    finally:
        probe.close()


def test_status_category_and_external_change(app: StackLensApp):
    probe, tab = _tab(app)
    try:
        p = tab.annotate
        folder = app.store.scene_dir("a-four")
        p.select_object(2)
        p.set_category("tray")
        assert load_labels(folder).object(2).category == "tray"
        p._guard(lambda: p.set_status("returned", ""))
        assert "needs a comment" in p.last_error
        p.set_status("returned", "cup is on the tray")
        assert load_labels(folder).review_comment == "cup is on the tray"
        # another program edits the file: the tab is asked, nothing is overwritten
        theirs = edits.set_category(load_labels(folder), 1, "crate")
        time.sleep(0.01)
        save_labels(folder, theirs)
        _wait(lambda: p.external.visible, timeout=5)
        p._guard(lambda: p.set_category("mug"))
        assert load_labels(folder).object(1).category == "crate"
        p.reload_from_disk()
        assert p.editor.labels.object(1).category == "crate" and not p.external.visible
    finally:
        probe.close()


def test_add_object_from_rectangle_and_grasp(app: StackLensApp):
    probe, tab = _tab(app)
    try:
        tab.show("b-bare")
        p = tab.annotate
        folder = app.store.scene_dir("b-bare")
        rgb_before = (folder / "rgb.png").read_bytes()
        segment = p.propose_object((150, 60, 420, 300))  # the tower's region
        assert segment.mask.sum() > 500 and p.proposal_actions.visible
        p.new_category.value = "box"
        new_id = p.accept_proposal()
        labels = load_labels(folder)
        assert labels.object(new_id).category == "box" and labels.object(new_id).instance == 1
        inst = np.asarray(__import__("PIL.Image", fromlist=["Image"]).open(folder / "instances.png"))
        assert (inst == 1).sum() == segment.mask.sum()
        assert (folder / "rgb.png").read_bytes() == rgb_before
        _wait(lambda: any(o.id == new_id and o.box is not None for o in p._view.objects))
        # grasp from two contacts
        from annotator import Grasp
        p.add_grasp(new_id, Grasp(200.0, 150.0, 40.0, 20.0, 0.0))
        assert len(load_labels(folder).object(new_id).grasps) == 1
    finally:
        probe.close()


def test_history_survives_reconnect_and_restart(app: StackLensApp, tmp_path: Path):
    probe, tab = _tab(app)
    tab.annotate.click_object(4)
    tab.annotate.click_object(3)
    probe.close()
    probe, tab = _tab(app)  # a page reload
    try:
        assert tab.annotate.editor.can_undo
    finally:
        probe.close()
    root = app.store.root
    app.stop()
    again = StackLensApp(root, port=0)  # a server restart
    try:
        probe, tab = _tab(again)
        assert tab.annotate.editor.can_undo
        tab.annotate.undo()
        assert Relation(4, 3) not in load_labels(root / "a-four").relations
        probe.close()
    finally:
        again.stop()


def test_workflow_filter_progress_next_unlabeled(app: StackLensApp):
    from app.workflow import SceneStatuses

    statuses = SceneStatuses(app.store)
    assert statuses.keys("unlabeled") == ["b-bare"] and statuses.keys("labeled") == ["a-four"]
    assert statuses.progress() == (1, 2) and "1 labelled of 2" in statuses.progress_markdown()
    assert statuses.next_unlabeled("a-four") == "b-bare" and statuses.next_unlabeled("b-bare") is None
    with pytest.raises(ValueError, match="filter is one of"):
        statuses.keys("done")
    # a scene whose labels cannot be read has its own filter, to find and fix it
    broken = make_box_scene(app.store.root, n_objects=2, scene_id="c-broken")
    (broken / "labels.json").write_text('{"objects": [')
    statuses.refresh()
    assert statuses.keys("error") == ["c-broken"] and statuses.progress() == (1, 3)
    shutil.rmtree(broken)
    statuses.refresh()
    probe, tab = _tab(app)
    try:
        tab.set_status_filter("unlabeled")
        assert tab.scenes.dropdown.options == ("b-bare",)
        _wait(lambda: tab.current_key == "b-bare")  # the tab follows the filtered list
        tab.set_status_filter("all")
        tab.show("a-four")
        assert tab.next_unlabeled() and tab.current_key == "b-bare"
        p = tab.annotate
        p.propose_object((150, 60, 420, 300))
        p.accept_proposal()
        p.set_status("labeled")
        assert app.editors.statuses.status("b-bare") == "labeled"
        assert "2 labelled of 2" in tab.workflow.progress.content
        assert load_labels(app.store.scene_dir("b-bare")).updated_by == "ana"
    finally:
        probe.close()


def test_suggest_accept_and_check_with_physics(tmp_path: Path):
    """On a generated scene: the geometric suggestion is one undoable edit marked suggested;
    the physics check of the rebuilt world lists where the labels disagree."""
    import shutil
    from types import SimpleNamespace

    root = tmp_path / "scenes"
    src = Path(__file__).resolve().parents[1] / "sample_scenes" / "test-s2-00001"
    shutil.copytree(src, root / src.name)
    truth = load_labels(root / src.name)
    stacklens = StackLensApp(root, port=0)
    probe, tab = _tab(stacklens)
    try:
        p = tab.annotate
        p.editor.apply("clear", lambda l: edits.replace_relations(l, [], suggested=False))
        p.suggest(wait=True)
        labels = p.editor.labels
        assert labels.relations and all(r.suggested for r in labels.relations)
        assert p.editor.undo_description.startswith("suggest")
        p.accept_suggestions()
        assert not any(r.suggested for r in load_labels(root / src.name).relations)
        # suggesting again keeps what the labeller confirmed, even where the model disagrees
        confirmed = p.editor.labels.relations
        first = confirmed[0]
        p.select_relation(first.child, first.parent)
        p.flip_selected()  # now the labeller says the reverse
        mine = set(p.editor.labels.relations)
        p.suggest(wait=True)
        after = p.editor.labels.relations
        assert mine <= set(after) and Relation(first.child, first.parent) not in after
        assert "left out" in p.physics.content and "contradict" in p.physics.content
        p.editor.undo()
        assert p.physics.content == ""  # the suggestion's note went with a later change
        p.editor.undo()  # back to the accepted suggestion
        assert set(p.editor.labels.relations) == set(confirmed)
        # make one label wrong, the physics check finds it
        child, parent = truth.relations[0].child, truth.relations[0].parent
        p.select_relation(child, parent)
        p.flip_selected()
        p.check_physics(wait=True)
        assert "disagree" in p.physics_text and "reversed" in p.physics_text
        assert p.physics.content == p.physics_text
        p.flip_selected()  # fixed: the list stays as a checklist, marked as made before it
        assert p.physics.content.startswith("*Checked before your later edits")
        assert p.physics_text in p.physics.content
        # a grasp by hand: two clicks on the selected object's points
        obj = truth.objects[0].id
        p.select_object(obj)
        p.start_grasp()
        view_obj = next(o for o in p._view.objects if o.id == obj)
        c, e = view_obj.box.center, view_obj.box.extents
        for dx in (-0.3, 0.3):
            top = c + np.array([dx * e[0], 0.0, 0.0])
            p.click_object(obj, SimpleNamespace(ray_origin=tuple(top + [0, 0, 1.0]),
                                                ray_direction=(0.0, 0.0, -1.0)))
        assert len(load_labels(root / src.name).object(obj).grasps) == 1 and p.mode == "relate"
        p.delete_last_grasp()
        assert load_labels(root / src.name).object(obj).grasps == ()
    finally:
        probe.close()
        stacklens.stop()
