"""The "Annotate" tab: click-to-relate in 3D, object and status edits, undo/redo, suggestions,
the physics check, objects from a dragged rectangle and grasps from two clicks.

Callbacks only translate events into calls: every edit is a pure function of
``annotator.edits`` applied through the scene's shared ``SceneEditor`` (which validates,
saves, records the undo step and tells every tab). This class keeps the per-tab state (the
selection, the click mode) and redraws from the editor's latest snapshot.
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import viser

from annotator import EditorEvent, ExternalChangeError, Grasp, Labels, SceneEditor, edits
from annotator.edits import object_name
from annotator.relation_diff import diff_markdown, diff_relations
from annotator.segmentation import Segment, add_instance, segment_rectangle, write_instances

from .annotate_view import (Selection, box_highlight_colors, draw_grasps, drawn_relations,
                            grasp_segments, highlight_colors, objects_markdown, prompt_markdown,
                            relabel_view, status_markdown, suggestion_markdown,
                            valid_selection)
from .editors import EditorRegistry
from .image_views import draw_overlay, resize_to_width
from .images_panel import ImagesPanel
from .picking import capture_rect_from_screen, grasp_from_contacts, nearest_point_on_ray
from .scene_cache import SceneCache
from .scene_layers import SceneLayers
from .scene_view import PANEL_IMAGE_WIDTH, SceneViewData

log = logging.getLogger(__name__)

ROOT = "/annotate"
NONE = "(none)"
STATUS_ACTIONS = ("Labeled", "Reviewed", "Return")
DIFF_COLORS = {"missing": (40, 200, 60), "extra": (230, 40, 40), "reversed": (250, 140, 0)}
STALE_CHECK = ("Checked before your later edits: press Check with physics again for the labels "
               "as they are now.")


GEOMETRIC_SOURCE = "geometric baseline"
SUGGESTION_SOURCES = {GEOMETRIC_SOURCE: "geometric", "trees on 3D descriptors (bundled)": "trees",
                      "GSAGED (bundled)": "gsaged",
                      "GVMRN (bundled)": "gvmrn", "VMRN (bundled)": "vmrn"}
"""What "Suggest relations" runs on the labelled boxes: a name of ``models.Pipeline``'s heads."""

class AnnotatePanel:
    def __init__(self, client: viser.ClientHandle, editors: EditorRegistry, cache: SceneCache,
                 layers: SceneLayers, images: ImagesPanel,
                 on_view: Callable[[SceneViewData], None] | None = None) -> None:
        self.client = client
        self.editors = editors
        self.cache = cache
        self.layers = layers
        self.images = images
        self.on_view = on_view  # the session refreshes the Scenes tab's texts
        self.key: str | None = None
        self.editor: SceneEditor | None = None
        self.selection = Selection()
        self.mode = "relate"  # or "grasp"
        self.drawn_version = -1
        self.proposal: Segment | None = None
        self.last_error: str | None = None
        self.physics_text = ""
        self._note: tuple[str, int, bool] | None = None  # (text, labels version, keep)
        self._grasp_contacts: list[np.ndarray] = []
        self._base: SceneViewData | None = None
        self._view: SceneViewData | None = None
        self._rgb: np.ndarray | None = None
        self._depth: np.ndarray | None = None
        self._camera = None
        self._unsubscribe: Callable[[], None] | None = None
        self._targets: dict[int, tuple[tuple, viser.SceneNodeHandle]] = {}  # object → box
        self._handles: dict[tuple[int, int], viser.SceneNodeHandle] = {}  # relation → ball
        self._lock = threading.RLock()
        self._build_gui(client.gui)
        self._wire(client)

    # -- GUI ------------------------------------------------------------------------------------
    def _build_gui(self, gui: viser.GuiApi) -> None:
        self.prompt = gui.add_markdown(prompt_markdown(Labels(), Selection(), "relate"))
        self.undo_button = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP, disabled=True)
        self.redo_button = gui.add_button("Redo", icon=viser.Icon.ARROW_FORWARD_UP, disabled=True)
        self.external = gui.add_markdown("", visible=False)
        self.external_choice = gui.add_button_group("Changed on disk",
                                                    ("Reload from disk", "Keep mine"),
                                                    visible=False)
        with gui.add_folder("Objects"):
            self.object_dropdown = gui.add_dropdown("Object", options=(NONE,))
            self.parent_dropdown = gui.add_dropdown(
                "Rests on", options=(NONE,),
                hint="Adds a relation: the selected object rests on the one picked here (the "
                     "object list shows the relations it has).")
            self.object_actions = gui.add_button_group(
                "Object", ("Clear relations", "Delete object"))
            self.grasp_actions = gui.add_button_group("Grasp", ("Grasp by hand", "Delete last"))
            self.category = gui.add_text("Category", initial_value="")
            self.relation_actions = gui.add_button_group("Relation", ("Flip", "Delete"))
            self.objects = gui.add_markdown("")
        with gui.add_folder("Suggestions"):
            self.suggest_source = gui.add_dropdown("Suggest from", tuple(SUGGESTION_SOURCES),
                                                   initial_value=GEOMETRIC_SOURCE)
            self.assist = gui.add_button_group(
                "Relations", ("Suggest", "Accept all", "Check with physics"))
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.physics = gui.add_markdown("")
        with gui.add_folder("New object"):
            self.new_object_help = gui.add_markdown(
                "Hold **Shift** and drag a rectangle around an object in the 3D view.")
            self.new_category = gui.add_text("New category", initial_value="object")
            self.proposal_actions = gui.add_button_group("Proposal", ("Accept", "Retry"),
                                                         visible=False)
        with gui.add_folder("Review"):
            self.status = gui.add_markdown("")
            self.comment = gui.add_text("Comment", initial_value="")
            self.status_actions = gui.add_button_group("Mark", STATUS_ACTIONS)

        def command(label: str, key, fn, modifier=None, description=None):
            handle = gui.add_command(label, hotkey=key, modifier=modifier,
                                     description=description)
            handle.on_trigger(lambda _: self._guard(fn))
            return handle

        self.commands = [
            command("Undo", "Z", self.undo, "cmd/ctrl"),
            command("Redo", "Z", self.redo, "cmd/ctrl+shift"),
            command("Redo (Y)", "Y", self.redo, "cmd/ctrl"),
            command("Flip selected relation", "F", self.flip_selected),
            command("Delete selected relation", "X", self.delete_selected),
            command("Clear relations of selected object", "C", self.clear_selected),
            command("Cancel", "escape", self.cancel),
            command("Suggest relations", "S", self.suggest),
            command("Accept suggestions", "A", self.accept_suggestions),
            command("Mark labeled", "L", lambda: self.set_status("labeled")),
            command("Grasp by hand", "G", self.start_grasp),
        ]

    def _wire(self, client: viser.ClientHandle) -> None:
        self.undo_button.on_click(lambda _: self._guard(self.undo))
        self.redo_button.on_click(lambda _: self._guard(self.redo))
        self.external_choice.on_click(lambda e: self._guard(
            self.reload_from_disk if e.target.value == "Reload from disk" else self.keep_mine))
        self.object_dropdown.on_update(lambda e: self._guard(
            lambda: self.select_object(_dropdown_id(e.target.value), from_list=True)))
        self.parent_dropdown.on_update(lambda e: self._guard(
            lambda: self._relate_from_list(_dropdown_id(e.target.value))))
        self.object_actions.on_click(lambda e: self._guard({
            "Clear relations": self.clear_selected,
            "Delete object": self.delete_selected_object}[e.target.value]))
        self.grasp_actions.on_click(lambda e: self._guard(
            self.start_grasp if e.target.value == "Grasp by hand" else self.delete_last_grasp))
        self.category.on_update(lambda e: self._guard(lambda: self.set_category(e.target.value)))
        self.relation_actions.on_click(lambda e: self._guard(
            self.flip_selected if e.target.value == "Flip" else self.delete_selected))
        self.assist.on_click(lambda e: self._guard({
            "Suggest": self.suggest, "Accept all": self.accept_suggestions,
            "Check with physics": self.check_physics}[e.target.value]))
        self.proposal_actions.on_click(lambda e: self._guard(
            self.accept_proposal if e.target.value == "Accept" else self.discard_proposal))
        self.status_actions.on_click(lambda e: self._guard(lambda: self.set_status(
            {"Labeled": "labeled", "Reviewed": "reviewed", "Return": "returned"}[e.target.value],
            self.comment.value)))

        @client.scene.on_rect_select(modifier="shift")
        def _(event) -> None:
            camera = event.client.camera
            self._guard(lambda: self.propose_object_from_screen(
                camera.position, camera.wxyz, camera.fov, camera.aspect,
                event.screen_min, event.screen_max))

    # -- showing a scene ------------------------------------------------------------------------
    def show(self, key: str, view: SceneViewData) -> None:
        """The session shows scene ``key`` (already drawn by the base layers)."""
        with self._lock:
            if self._unsubscribe is not None:
                self._unsubscribe()
                self._unsubscribe = None
            self.key, self._base = key, view
            self.selection, self.mode, self.proposal = Selection(), "relate", None
            self.last_error = None
            self._grasp_contacts = []
            self.physics_text = ""
            self.physics.content = ""
            self._note = None
            self._clear_node("diff")
            self._clear_node("proposal")
            self.proposal_actions.visible = False
            try:
                self.editor = self.editors.get(key)
                scene = self.cache.store.load(key)[0]
                # RGB-only scenes (VMRD): relations and boxes are edited, depth tools say why not
                self._rgb, self._camera = scene.rgb(), scene.camera
                self._depth = scene.depth_m() if scene.has_depth else None
            except Exception as exc:
                self.editor = None
                self._say(f"cannot edit {key}: {exc}")
                return
            self._remove_targets()
            self._unsubscribe = self.editor.subscribe(self._on_editor_event)
            self.drawn_version = -1
            self.redraw(force=True)

    def clear(self) -> None:
        """No scene is open (a scene that cannot be loaded is shown): nothing of the last
        scene may stay on screen, in 3D or in the panel."""
        with self._lock:
            if self._unsubscribe is not None:
                self._unsubscribe()
                self._unsubscribe = None
            self.editor, self.key, self._base = None, None, None
            self.selection, self.mode, self.proposal = Selection(), "relate", None
            self.last_error = None
            self._remove_targets()
            for node in ("grasps", "diff", "proposal"):
                self._clear_node(node)
            self.proposal_actions.visible = False
            self.object_dropdown.options = [NONE]
            self.object_dropdown.value = NONE
            self.parent_dropdown.options = [NONE]
            self.parent_dropdown.value = NONE
            self.category.value = ""
            self.objects.content = ""
            self.status.content = "*No scene is open for editing.*"
            self.prompt.content = ""
            self.physics_text = ""
            self.physics.content = ""
            self._note = None
            self._hide_external()
            self.undo_button.disabled = self.redo_button.disabled = True

    def close(self) -> None:
        self.clear()

    def _on_editor_event(self, event: EditorEvent) -> None:
        if event.kind == "external":
            self._show_external(str(event.description))
            return
        self.redraw()

    def redraw(self, force: bool = False) -> None:
        """Draw the editor's latest labels (skips when this tab already shows them)."""
        with self._lock:
            if self.editor is None or self._base is None:
                return
            version, labels = self.editor.snapshot()
            if version == self.drawn_version and not force:
                return
            self.drawn_version = version
            self._age_note(version)
            if any(o.instance is not None and o.id not in {v.id for v in self._base.objects}
                   for o in labels.objects):
                try:  # a new object's mask is on disk: rebuild its geometry once
                    self._base = self.cache.get(self.key)
                except Exception as exc:
                    log.warning("cannot rebuild %s: %s", self.key, exc)
            self.selection = valid_selection(self.selection, labels)
            view = relabel_view(self._base, labels)
            relations = drawn_relations(labels, view.objects)
            view = replace(
                view, arrow_colors=highlight_colors(relations, view.arrow_colors, self.selection),
                box_colors=box_highlight_colors(view.objects, view.box_colors, self.selection))
            self._view = view
            with self.client.atomic():
                self.layers.draw_labels(view)
                self._update_texts(labels)
                if self.on_view is not None:
                    self.on_view(view)
                self._draw_targets(view, relations)
                self._draw_grasps(labels)
            if self._rgb is not None:  # the 2D overlay last: the 3D view and texts come first
                order = {o.id: o.order for o in view.objects}
                overlay = draw_grasps(draw_overlay(self._rgb, labels, order), labels,
                                      self.selection.object)
                self.images.rgb.image = resize_to_width(overlay, PANEL_IMAGE_WIDTH)
            ext = self.editor.external_change
            if ext is not None:
                self._show_external(str(ext))

    def _update_texts(self, labels) -> None:
        sel = self.selection
        names = [NONE] + [object_name(labels, o.id) for o in labels.objects]
        self.object_dropdown.options = names
        self.object_dropdown.value = _dropdown_name(labels, sel.object)
        self.parent_dropdown.options = [NONE] + [object_name(labels, o.id) for o in labels.objects
                                                 if o.id != sel.object]
        self.parent_dropdown.value = NONE
        self.category.value = labels.object(sel.object).category if sel.object else ""
        self.objects.content = objects_markdown(labels, sel)
        self.status.content = status_markdown(labels, self.editors.user)
        self.prompt.content = prompt_markdown(labels, sel, self.mode) + (
            f"  \n⚠ {self.last_error}" if self.last_error else "")
        if self.editor is not None:
            self.undo_button.disabled = not self.editor.can_undo
            self.redo_button.disabled = not self.editor.can_redo

    def _draw_targets(self, view: SceneViewData, relations) -> None:
        """Click targets: a faint box per object (point clouds take no clicks) and a small
        ball at the middle of each arrow. Only targets that changed are sent again."""
        import viser.transforms as vtf

        s = self.client.scene
        boxes = {o.id: o for o in view.objects if o.box is not None}
        for obj_id in [i for i in self._targets if i not in boxes]:
            self._targets.pop(obj_id)[1].remove()
        for obj in boxes.values():
            shape = (tuple(np.round(obj.box.center, 5)), tuple(np.round(obj.box.extents, 5)))
            if obj.id in self._targets and self._targets[obj.id][0] == shape:
                continue
            if obj.id in self._targets:
                self._targets.pop(obj.id)[1].remove()
            box = s.add_box(f"{ROOT}/targets/{obj.id}", color=obj.color,
                            dimensions=tuple(obj.box.extents + 0.01 * view.size),
                            opacity=0.07, position=obj.box.center,
                            wxyz=vtf.SO3.from_matrix(obj.box.rotation).wxyz,
                            cast_shadow=False, receive_shadow=False)
            box.on_click(lambda e, i=obj.id: self._guard(lambda: self.click_object(i, e)))
            box.on_click(modifier="shift")(
                lambda e, i=obj.id: self._guard(lambda: self.click_object(i, e, extra=True)))
            self._targets[obj.id] = (shape, box)
        wanted = {(r.child, r.parent): k for k, r in enumerate(relations)}
        for rel in [r for r in self._handles if r not in wanted]:
            self._handles.pop(rel).remove()
        radius = max(2.0 * view.arrow_style.head_radius, 1e-3)
        for (c, p), k in wanted.items():
            mid = view.arrows[k].mean(axis=0)
            color = tuple(int(v) for v in view.arrow_colors[k])
            ball = self._handles.get((c, p))
            if ball is None:
                ball = s.add_icosphere(f"{ROOT}/handles/{c}-{p}", radius=radius, color=color,
                                       position=mid, cast_shadow=False, receive_shadow=False)
                ball.on_click(lambda e, c=c, p=p: self._guard(lambda: self.select_relation(c, p)))
                self._handles[(c, p)] = ball
            else:
                if tuple(ball.color) != color:
                    ball.color = color
                if not np.allclose(ball.position, mid):
                    ball.position = mid
                if ball.radius != radius:
                    ball.radius = radius

    # -- actions (the programmatic API used by tests and the benchmark) ------------------------
    def click_object(self, obj: int, event=None, extra: bool = False) -> None:
        """A click on object ``obj`` in 3D: in grasp mode, a finger contact; with a child
        waiting, ``obj`` is (one of) its parent(s); otherwise it becomes the selected object
        and waits for its parent."""
        with self._lock:
            if self.mode == "grasp" and event is not None:
                self._grasp_contact(obj, event)
                return
            sel = self.selection
            if sel.pending_child is None or sel.pending_child == obj and not sel.extra_parents:
                self.selection = Selection(object=obj, pending_child=obj)
                self._refresh()
                return
            if extra:
                if obj not in sel.extra_parents:
                    self.selection = replace(sel, extra_parents=sel.extra_parents + (obj,))
                self._refresh()
                return
            child, parents = sel.pending_child, [*sel.extra_parents, obj]
            self.selection = Selection(object=child)
        self.relate(child, parents)

    def relate(self, child: int, parents: list[int]) -> None:
        labels = self._editor().labels
        names = ", ".join(object_name(labels, p) for p in parents)
        self._apply(f"{object_name(labels, child)} rests on {names}",
                    lambda l: edits.add_relations(l, child, parents))

    def select_object(self, obj: int | None, from_list: bool = False) -> None:
        with self._lock:
            if obj == self.selection.object:
                return
            self.selection = Selection(object=obj, pending_child=obj if from_list else None)
            self._refresh()

    def select_relation(self, child: int, parent: int) -> None:
        with self._lock:
            self.selection = Selection(relation=(child, parent))
            self._refresh()

    def cancel(self) -> None:
        with self._lock:
            self.selection, self.mode, self._grasp_contacts = Selection(), "relate", []
            self.last_error = None
            self._refresh()

    def flip_selected(self) -> None:
        rel = self._selected_relation()
        self._apply("flip relation", lambda l: edits.flip_relation(l, *rel))
        with self._lock:  # the flipped relation stays selected, and the panel says so
            self.selection = Selection(relation=(rel[1], rel[0]))
        self.redraw(force=True)

    def delete_selected(self) -> None:
        child, parent = rel = self._selected_relation()
        labels = self._editor().labels
        what = f"{object_name(labels, child)} rests on {object_name(labels, parent)}"
        self._apply("delete relation", lambda l: edits.remove_relation(l, *rel))
        self._tell_removed(f"Deleted: {what}.")

    def clear_selected(self) -> None:
        obj = self._selected_object()
        name = object_name(self._editor().labels, obj)
        self._apply(f"clear relations of #{obj}", lambda l: edits.clear_relations(l, obj))
        self._tell_removed(f"Cleared the relations of {name}.")

    def delete_selected_object(self) -> None:
        obj = self._selected_object()
        name = object_name(self._editor().labels, obj)
        self._apply(f"delete object #{obj}", lambda l: edits.delete_object(l, obj))
        self._tell_removed(f"Deleted {name} and its relations.")

    def _tell_removed(self, message: str) -> None:
        """A removal said out loud: its keys also work while another tab is open, where the
        selection it acts on is not shown."""
        self.client.add_notification("Annotate", f"{message} Undo (Ctrl+Z) brings it back.",
                                     auto_close_seconds=6.0)

    def set_category(self, category: str) -> None:
        obj = self.selection.object
        if obj is None or not category.strip():
            return
        if self._editor().labels.object(obj).category == category.strip():
            return
        self._apply(f"#{obj} is a {category.strip()}",
                    lambda l: edits.set_category(l, obj, category))

    def set_status(self, status: str, comment: str | None = None) -> None:
        self._apply(f"mark {status}", lambda l: edits.set_status(l, status, comment))

    def undo(self) -> None:
        editor = self._editor()
        if not editor.can_undo:
            raise ValueError("nothing to undo")
        editor.undo()

    def redo(self) -> None:
        editor = self._editor()
        if not editor.can_redo:
            raise ValueError("nothing to redo")
        editor.redo()

    def reload_from_disk(self) -> None:
        self._editor().reload_from_disk()
        self._hide_external()

    def keep_mine(self) -> None:
        self._editor().keep_mine()
        self._hide_external()

    def _relate_from_list(self, parent: int | None) -> None:
        """A pick in the "Rests on" list adds that relation; the list goes back to (none)
        whether the edit went through or was refused, so it never shows a relation that is
        not there."""
        obj = self.selection.object
        if parent is None or obj is None:
            return
        try:
            self.relate(obj, [parent])
        finally:
            self.parent_dropdown.value = NONE  # calls back here with None: nothing happens

    # -- suggestions and the physics check -----------------------------------------------------
    def suggest(self, wait: bool = False) -> threading.Thread:
        """Relations among the labelled boxes from the source chosen in "Suggest from" (the
        geometric baseline or a bundled relation model), as one undoable edit (off the event
        loop). The labeller's confirmed relations stay; suggestions that contradict them are
        left out (``annotator.edits.add_suggestions``)."""
        from .annotate_assist import suggest_relations

        editor, key = self._editor(), self.key
        source = self.suggest_source.value

        def work() -> None:
            scene, _ = self.cache.store.load(key)
            relations = suggest_relations(scene, editor.labels, SUGGESTION_SOURCES[source])
            counts = {}

            def edit(labels):
                labels, counts["added"], counts["left_out"] = edits.add_suggestions(labels,
                                                                                    relations)
                return labels

            editor.apply(f"suggest {len(relations)} relation(s) ({source})", edit)
            with self._lock:
                if self.key == key:
                    self._show_note(suggestion_markdown(source, counts["added"],
                                                        counts["left_out"]), editor.version)
        return self._background("Suggesting relations…", work, wait)

    def accept_suggestions(self) -> None:
        self._apply("accept suggestions", edits.accept_suggestions)

    def check_physics(self, wait: bool = False) -> threading.Thread:
        """Rebuild the synthetic world, run the removal test, show where labels and physics
        disagree (list here, coloured arrows in 3D)."""
        from .annotate_assist import physics_relations

        editor, key = self._editor(), self.key

        def work() -> None:
            scene, _ = self.cache.store.load(key)
            version, labels = editor.snapshot()
            diff = diff_relations(labels.relations, physics_relations(scene, labels))
            with self._lock:
                if self.key != key:
                    self.physics.content = ""
                    return
                self.physics_text = diff_markdown(labels, diff)
                self._show_note(self.physics_text, version, keep=True)
                self._draw_diff(diff)
        return self._background("Running the removal test…", work, wait)

    def _show_note(self, text: str, version: int, keep: bool = False) -> None:
        """Show the result of Suggest or of the physics check, made on the labels of
        ``version``. After a later edit a suggestion note goes away; a physics list (``keep``)
        stays as the labeller's checklist, marked as made before the edits."""
        self._note = (text, version, keep)
        self.physics.content = text
        if self.editor is not None:
            self._age_note(self.editor.version)

    def _age_note(self, version: int) -> None:
        if self._note is None or version <= self._note[1]:
            return
        text, _, keep = self._note
        self._note = None
        self.physics.content = (f"*{STALE_CHECK}*\n\n{text}" if keep else "")

    def _draw_diff(self, diff) -> None:
        self._clear_node("diff")
        view = self._view
        if view is None:
            return
        by_id = {o.id: o for o in view.objects if o.centroid is not None}
        pairs, colors = [], []
        for kind in ("missing", "extra", "reversed"):
            for r in getattr(diff, kind):
                a, b = (r.parent, r.child) if kind == "reversed" else (r.child, r.parent)
                if a in by_id and b in by_id:
                    lift = np.array([0, 0, 0.02 * view.size])
                    pairs.append([by_id[a].centroid + lift, by_id[b].centroid + lift])
                    colors.append(DIFF_COLORS[kind])
        if pairs:
            st = view.arrow_style
            self.client.scene.add_arrows(f"{ROOT}/diff", np.asarray(pairs, np.float32),
                                         np.asarray(colors, np.uint8),
                                         shaft_radius=0.7 * st.shaft_radius,
                                         head_radius=st.head_radius, head_length=st.head_length)

    # -- a new object from a rectangle ---------------------------------------------------------
    def propose_object_from_screen(self, position, wxyz, fov, aspect, screen_min, screen_max
                                   ) -> Segment:
        scene, _ = self.cache.store.load(self._key())
        rect = capture_rect_from_screen(scene.depth_m(), scene.camera, np.asarray(position),
                                        np.asarray(wxyz), fov, aspect, screen_min, screen_max)
        return self.propose_object(rect)

    def propose_object(self, rect) -> Segment:
        """Segment the rectangle (capture-image pixels) and show the result for accept/retry."""
        scene, labels = self.cache.store.load(self._key())
        inst = scene.instances()
        occupied = None if inst is None else np.isin(
            inst, [o.instance for o in labels.objects if o.instance is not None])
        segment = segment_rectangle(scene.depth_m(), scene.rgb(), scene.camera, rect, occupied)
        with self._lock:
            self.proposal = segment
            pts = segment.points[:: max(1, len(segment.points) // 4000)]
            self.client.scene.add_point_cloud(
                f"{ROOT}/proposal", (pts - pts.mean(0)).astype(np.float32),
                np.tile(np.array([[255, 0, 200]], np.uint8), (len(pts), 1)),
                point_size=0.004, position=pts.mean(0))
            self.proposal_actions.visible = True
            self.new_object_help.content = (
                f"Proposed object: {int(segment.mask.sum())} pixels, box {list(segment.bbox)}. "
                "Accept it (with the category above) or retry with another rectangle.")
        return segment

    def accept_proposal(self) -> int:
        """Write the mask to instances.png (atomically) and add the object as one edit."""
        with self._lock:
            segment = self.proposal
            if segment is None:
                raise ValueError("no proposed object: drag a rectangle first")
            self.proposal = None
            self.proposal_actions.visible = False
            self._clear_node("proposal")
        scene, labels = self.cache.store.load(self._key())
        category = self.new_category.value.strip() or "object"
        image, instance = add_instance(scene.instances(), segment.mask,
                                       keep=[o.instance for o in labels.objects
                                             if o.instance is not None])
        write_instances(scene.root / "instances.png", image)
        new_id: list[int] = []

        def add(labels):
            out, i = edits.add_object(labels, category, segment.bbox, instance)
            new_id.append(i)
            return out
        self._apply(f"add {category}", add)
        with self._lock:
            self.selection = Selection(object=new_id[-1]) if new_id else self.selection
            self.new_object_help.content = "Object added. Drag another rectangle (Shift) to add more."
            self._refresh()
        return new_id[-1]

    def discard_proposal(self) -> None:
        with self._lock:
            self.proposal = None
            self.proposal_actions.visible = False
            self._clear_node("proposal")

    # -- grasps by hand ------------------------------------------------------------------------
    def start_grasp(self) -> None:
        obj = self._selected_object()
        with self._lock:
            self.mode, self._grasp_contacts = "grasp", []
            self.selection = Selection(object=obj)
            self._refresh()

    def _grasp_contact(self, obj: int, event) -> None:
        if obj != self.selection.object:
            raise ValueError("click the finger contacts on the selected object")
        scene, labels = self.cache.store.load(self._key())
        inst = scene.instances()
        instance = labels.object(obj).instance
        if inst is None or instance is None:
            raise ValueError(f"{object_name(labels, obj)} has no mask: its points are unknown")
        from annotator import depth_to_points_world

        pts, flat = depth_to_points_world(scene.depth_m(), scene.camera, 2)
        pts = pts[inst.reshape(-1)[flat] == instance]
        self._grasp_contacts.append(nearest_point_on_ray(pts, np.asarray(event.ray_origin),
                                                         np.asarray(event.ray_direction)))
        if len(self._grasp_contacts) < 2:
            self.prompt.content = "**Grasp:** first contact set; click the second one."
            return
        grasp = grasp_from_contacts(scene.camera, *self._grasp_contacts)
        self.mode, self._grasp_contacts = "relate", []
        self.add_grasp(obj, grasp)

    def delete_last_grasp(self) -> None:
        obj = self._selected_object()
        n = len(self._editor().labels.object(obj).grasps)
        if n == 0:
            raise ValueError(f"#{obj} has no grasp to delete")
        self._apply(f"delete grasp of #{obj}", lambda l: edits.remove_grasp(l, obj, n - 1))

    def _draw_grasps(self, labels) -> None:
        if self._depth is None or self._camera is None:
            return
        segs, colors = grasp_segments(labels, self._depth, self._camera, self.selection.object)
        if len(segs):
            self.client.scene.add_line_segments(f"{ROOT}/grasps", segs, colors, thickness=3.0,
                                                thickness_units="screen")
        else:
            self._clear_node("grasps")

    def add_grasp(self, obj: int, grasp: Grasp) -> None:
        self._apply(f"grasp on #{obj}", lambda l: edits.add_grasp(l, obj, grasp))

    # -- internals ------------------------------------------------------------------------------
    def _apply(self, description: str, fn) -> None:
        self._editor().apply(description, fn)
        # the edit's own event has usually redrawn already, so the prompt is reset here
        self._forget_error()
        self.redraw()

    def _refresh(self) -> None:
        self.redraw(force=True)

    def _editor(self) -> SceneEditor:
        if self.editor is None:
            raise ValueError("no scene is open for editing")
        return self.editor

    def _key(self) -> str:
        if self.key is None:
            raise ValueError("no scene is open")
        return self.key

    def _selected_relation(self) -> tuple[int, int]:
        if self.selection.relation is None:
            raise ValueError("select a relation first: click the ball on its arrow")
        return self.selection.relation

    def _selected_object(self) -> int:
        if self.selection.object is None:
            raise ValueError("select an object first: click its box or pick it in the list")
        return self.selection.object

    def _guard(self, fn: Callable[[], object]) -> None:
        """Run a UI action; a refused edit is told to the labeller, never a traceback."""
        try:
            fn()
        except ExternalChangeError as exc:
            self._show_external(str(exc))
        except ValueError as exc:  # RelationError is a ValueError
            self._say(str(exc))
        except Exception as exc:
            log.exception("annotate action failed")
            self._say(f"unexpected error: {type(exc).__name__}: {exc}")
        else:
            self._forget_error()

    def _forget_error(self) -> None:
        """An action went through: the last refusal's warning no longer applies."""
        with self._lock:
            if self.last_error is None:
                return
            self.last_error = None
            self.prompt.content = ("" if self.editor is None else
                                   prompt_markdown(self.editor.labels, self.selection, self.mode))

    def _say(self, message: str) -> None:
        with self._lock:
            self.last_error = message
            self.prompt.content = f"⚠ {message}"
        self.client.add_notification("Not done", message, color="red", auto_close_seconds=8.0)

    def _show_external(self, message: str) -> None:
        self.external.content = f"⚠ {message}"
        self.external.visible = True
        self.external_choice.visible = True

    def _hide_external(self) -> None:
        self.external.visible = False
        self.external_choice.visible = False

    def _background(self, title: str, work: Callable[[], None], wait: bool) -> threading.Thread:
        """Run ``work`` off the event loop with the progress bar shown; errors are told."""
        def run() -> None:
            self.progress.visible = True
            try:
                self._guard(work)
            finally:
                self.progress.visible = False
        thread = threading.Thread(target=run, name="annotate-work", daemon=True)
        self.physics.content = f"*{title}*"
        thread.start()
        if wait:
            thread.join()
        return thread

    def _remove_targets(self) -> None:
        for _, handle in self._targets.values():
            handle.remove()
        for handle in self._handles.values():
            handle.remove()
        self._targets, self._handles = {}, {}

    def _clear_node(self, name: str) -> None:
        self.client.scene.add_frame(f"{ROOT}/{name}", show_axes=False).remove()


def _dropdown_id(value: str) -> int | None:
    head, sep, number = value.rpartition(" #")
    if value == NONE or not sep or not number.isdigit():
        return None
    return int(number)


def _dropdown_name(labels, obj: int | None) -> str:
    if obj is None or obj not in labels.object_ids:
        return NONE
    return object_name(labels, obj)
