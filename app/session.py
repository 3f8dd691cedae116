"""One browser tab: its panels, its 3D layers and which scene it shows.

viser runs sync callbacks in a thread pool, so two events of the same tab can run at once:
every state change goes through ``show`` under the tab's lock, and a request that was
superseded while it waited (rapid "next" clicks) is dropped. The callbacks below only turn
events into calls on this class.
"""
from __future__ import annotations

import itertools
import logging
import threading

import viser

from annotator import FormatError, Store
from models.catalog import find_models

from .annotate_panel import ROOT as ANNOTATE_ROOT, AnnotatePanel
from .browsing import neighbours, step_key
from .editors import EditorRegistry
from .images_panel import ImagesPanel
from .layers_panel import COLOR_MODE_LABELS, LayersPanel
from .evaluate_panel import EvaluatePanel, EvaluateTab
from .model_assist import AssistPanel, ModelAssist
from .model_panel import DIFF, ModelPanel, ModelServices, ModelTab
from .predicted_order import shared_grasp_predictor, shared_order_predictor
from .replanned_order import shared_replanner
from .scene_cache import SceneCache
from .scene_layers import LayerState, SceneLayers
from .scene_view import Framing, FrustumView, same_viewpoint
from .robot_panel import RobotController, RobotPanel
from .scenes_panel import NEXT, RESCAN, ScenesPanel
from .shape_layers import ROOT as SHAPE_ROOT
from .shape_panel import ShapePanel
from .workflow import ALL
from .workflow_panel import WorkflowPanel

log = logging.getLogger(__name__)

IMAGES_PANEL_WIDTH = 320  # CSS pixels


class ClientSession:
    def __init__(self, client: viser.ClientHandle, store: Store, cache: SceneCache,
                 editors: EditorRegistry | None = None,
                 models: ModelServices | None = None) -> None:
        self.client = client
        self.store = store
        self.cache = cache
        self.current_key: str | None = None
        self.last_error: str | None = None
        self._keys = store.keys()
        self._lock = threading.RLock()  # guards everything below and the tab's viser handles
        self._ticket_lock = threading.Lock()
        self._tickets = itertools.count(1)
        self._latest = 0
        self._shown_from: FrustumView | None = None  # capture camera of the last scene shown
        self.started = threading.Event()  # set once the first scene (or the empty notice) shows

        gui = client.gui
        tabs = gui.add_tab_group()
        with tabs.add_tab("Scenes", viser.Icon.STACK_2):
            self.scenes = ScenesPanel(gui, self._keys)
            self.workflow = WorkflowPanel(gui)
        annotate_tab = tabs.add_tab("Annotate", viser.Icon.PENCIL)
        self.editors = editors or EditorRegistry(store, watch_interval=None)
        models = models or ModelServices(find_models())
        with tabs.add_tab("Model", viser.Icon.BRAIN):
            self.model = ModelTab(client, store, cache, models, lambda: self.current_key,
                                  ModelPanel(gui, models.catalog), self.editors)
            self.assist = ModelAssist(client, self.model, self.editors, self.open_and_run,
                                      AssistPanel(gui))
        with tabs.add_tab("Evaluate", viser.Icon.CHART_BAR):
            self.evaluate = EvaluateTab(client, store, models, self.model.chosen_models,
                                        self.open_with_diff, EvaluatePanel(gui, str(store.root)))
        with tabs.add_tab("Robot", viser.Icon.ROBOT):
            robot_panel = RobotPanel(gui)
        state = LayerState()
        self.layers_panel = LayersPanel(gui, state)
        self.shape = ShapePanel(client, store)  # 3D voxels, grasp areas, PCA axes
        images = gui.add_panel()
        with images.add_tab("Images", viser.Icon.PHOTO):
            self.images = ImagesPanel(gui)
        images.dock_left()
        images.set_width(IMAGES_PANEL_WIDTH)
        self.layers = SceneLayers(client.scene, state)
        with annotate_tab:
            self.annotate = AnnotatePanel(client, self.editors, cache, self.layers, self.images,
                                          on_view=self._labels_changed)
        # roots of the Annotate tab's click targets and grasps and of the 3D-shape layers, so
        # that the arm preview can hide each subtree at once (their nodes go under these)
        self._preview_hides = [client.scene.add_frame(root, show_axes=False)
                               for root in (ANNOTATE_ROOT, SHAPE_ROOT)]
        self.robot = RobotController(client, store, robot_panel, self._show_scene_for_robot,
                                     shared_order_predictor(),
                                     predict_grasps=shared_grasp_predictor(),
                                     replanner=shared_replanner)
        self._wire()

    # -- commands (also the programmatic API used by tests and the benchmark) ----------------
    def show(self, key: str) -> bool:
        """Show scene ``key``; on a bad scene, show the error and notify the tab. Returns
        whether the scene is now shown (False also when a newer request superseded it)."""
        with self._ticket_lock:
            ticket = next(self._tickets)
            self._latest = ticket
        with self._lock:
            if ticket != self._latest:
                return False
            self.current_key = key
            self.scenes.select(key)
            try:
                view = self.cache.get(key)
            except FormatError as exc:
                self._show_error(key, str(exc))
                return False
            except Exception as exc:  # a bug must not take the tab down or reach the browser
                log.exception("cannot show scene %r", key)
                self._show_error(key, f"unexpected error: {type(exc).__name__}: {exc}")
                return False
            with self.client.atomic():
                self.layers.draw(view)
                self.scenes.show(view)
                self.images.show(view)
                if self._shown_from is None or not same_viewpoint(self._shown_from, view.frustum):
                    self.frame(view.framing)
                self._shown_from = view.frustum
            self.annotate.show(key, view)
            self.shape.show(key)
            self.last_error = None
            self.robot.set_scene(key)
        self.model.scene_shown(key)
        self.cache.prefetch(neighbours(self._keys, key))
        return True

    def step(self, delta: int) -> bool:
        """Show the scene ``delta`` places after the current one (wrapping around)."""
        with self._lock:
            key = step_key(self._keys, self.current_key, delta)
            return key is not None and self.show(key)

    def rescan(self) -> None:
        """Re-read the scene folder (new scenes written by the generator appear)."""
        with self._lock:
            self.editors.statuses.refresh()
            self.workflow.progress.content = self.editors.statuses.progress_markdown()
            self._keys = self.editors.statuses.keys(self.workflow.filter.value)
            # Dropping the shown key makes the dropdown (and so the tab) switch to the first.
            self.scenes.set_keys(self._keys)
            if self.current_key in self._keys:
                self.scenes.select(self.current_key)
            elif not self._keys:
                self._show_empty()

    def start(self) -> None:
        """Show the first scene (or say the folder is empty)."""
        self.workflow.progress.content = self.editors.statuses.progress_markdown()
        try:
            if self._keys:
                self.show(self._keys[0])
            else:
                self._show_empty()
        finally:
            self.started.set()

    def open_and_run(self, key: str) -> None:
        """Show scene ``key`` and run the chosen models on it."""
        if self.show(key):
            self.model.run(key)

    def open_with_diff(self, key: str) -> None:
        """Show scene ``key`` and run the chosen models on it, drawn as a diff against the
        labels (a scene picked from the Evaluate tab)."""
        if self.show(key):
            self.model.set_mode(DIFF)
            self.model.run(key)

    def close(self) -> None:
        """The tab went away: stop its background work."""
        self.annotate.close()
        self.model.close()
        self.assist.close()
        self.evaluate.close()
        self.robot.close()

    def set_layer(self, layer: str, visible: bool) -> None:
        with self._lock:
            self.layers.set_visible(layer, visible)
            self.layers_panel.checkboxes[layer].value = visible  # in sync when set from code

    def set_color_mode(self, label: str) -> None:
        with self._lock:
            self.layers.set_color_mode(COLOR_MODE_LABELS[label])
            self.layers_panel.color_mode.value = label

    def frame(self, framing: Framing | None = None) -> None:
        """Point this tab's camera at the scene (no-op until the browser reported its camera)."""
        with self._lock:
            framing = framing or (self.layers.view.framing if self.layers.view else None)
            if framing is None:
                return
            camera = self.client.camera
            if camera.update_timestamp == 0.0:
                return  # the server's initial camera applies
            try:
                camera.up_direction = framing.up
                camera.position = framing.position
                camera.look_at = framing.look_at
            except (ValueError, AssertionError):
                log.warning("could not frame the camera of client %s", self.client.client_id)

    def set_status_filter(self, status: str) -> None:
        """Browse only the scenes with ``status`` ("all" for every scene)."""
        with self._lock:
            self._keys = self.editors.statuses.keys(status)
            self.workflow.filter.value = status
            self.scenes.set_keys(self._keys)
            if self.current_key in self._keys:
                self.scenes.select(self.current_key)

    def next_unlabeled(self) -> bool:
        key = self.editors.statuses.next_unlabeled(self.current_key)
        if key is None:
            self.client.add_notification("All labelled", "No unlabeled scene is left.",
                                         auto_close_seconds=5.0)
            return False
        if key not in self._keys:
            self.set_status_filter(ALL)
        return self.show(key)

    # -- internals ---------------------------------------------------------------------------
    def _labels_changed(self, view) -> None:
        self.scenes.info.content = view.info_markdown  # its counts and status
        self.scenes.order.content = view.order_markdown
        self.workflow.progress.content = self.editors.statuses.progress_markdown()

    def _show_scene_for_robot(self, visible: bool) -> None:
        """The arm preview draws the objects itself: the captured points, boxes and arrows
        would stand still while the objects move, so they hide while it is shown; so do the
        Annotate tab's click targets, the 3D-shape layers and the model's prediction."""
        with self._lock:
            for layer in ("points", "boxes", "labels", "arrows"):
                node = self.layers.node(layer)
                if node is not None:
                    node.visible = visible and getattr(self.layers.state, layer)
            for root in self._preview_hides:
                root.visible = visible
        self.model.set_arm_preview(not visible)

    def _show_error(self, key: str, message: str) -> None:
        """Scene ``key`` cannot be loaded: say why, and leave nothing of the scene shown before
        it in any tab (its layers, labels, model result, arm preview)."""
        self.last_error = message
        self.annotate.clear()
        with self.client.atomic():
            self.layers.clear()
            self.shape.clear()
            self.scenes.show_error(key, message)
            self.images.show_blank("cannot load scene")
        self.robot.set_scene(key, message)  # ▶ Play then says why it cannot be previewed
        self.model.scene_shown(key)
        self.client.add_notification("Cannot show scene", message, color="red",
                                     auto_close_seconds=15.0)

    def _show_empty(self) -> None:
        self.current_key = None
        with self.client.atomic():
            self.layers.clear()
            self.shape.clear()
            self.scenes.show_empty(str(self.store.root))
            self.images.show_blank("no scenes")

    def _wire(self) -> None:
        panel = self.scenes

        @panel.dropdown.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.target.value != self.current_key and event.target.value in self._keys:
                self.show(event.target.value)

        @panel.navigation.on_click
        def _(event: viser.GuiEvent) -> None:
            action = event.target.value
            if action == RESCAN:
                self.rescan()
            else:
                self.step(1 if action == NEXT else -1)

        for name, checkbox in self.layers_panel.checkboxes.items():
            checkbox.on_update(lambda event, name=name: self.set_layer(name, event.target.value))
        self.layers_panel.color_mode.on_update(
            lambda event: self.set_color_mode(event.target.value))
        self.layers_panel.reset_view.on_click(lambda _: self.frame())
        self.workflow.filter.on_update(lambda event: self.set_status_filter(event.target.value))
        self.workflow.next_unlabeled.on_click(lambda _: self.next_unlabeled())

