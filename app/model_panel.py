"""The "Model" tab: run a detector + relation head on the shown scene and draw the prediction.

``ModelPanel`` holds the widgets; ``ModelTab`` is the tab's state and the programmatic API used
by the session, tests and the benchmark. Inference runs on the tab's own worker thread, never
in a viser callback, so the tab stays responsive; a result that arrives after the user moved to
another scene (or ran again) is dropped, and each tab has its own worker and results, so two
tabs never mix. Loaded Pipelines are shared by all tabs through ``PipelineCache``. Every failure
(a bad checkpoint, a scene without depth, a model that raises) becomes a notification naming
the cause; nothing reaches the browser as a traceback.
"""
from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import viser

from annotator import Camera, EditorEvent, FormatError, Labels, Scene, Store
from models.catalog import GT_BOXES, ModelCatalog, ModelEntry, PipelineCache, depth_problem
from models.checkpoint import CheckpointError
from models.diff import SceneDiff, diff_prediction
from models.evaluate import EvalCache
from models.pipeline import SCORE_THRESHOLD, Prediction

from .image_views import placeholder_image
from .model_view import (PredictedObject, PredictionView, build_prediction_view,
                         numbered_by_labels, predicted_objects, timings_line)
from .diff_view import DiffView, build_diff_view
from .editors import EditorRegistry
from .scene_cache import SceneCache
from .scene_view import SceneViewData
from .text_views import escape_markdown

log = logging.getLogger(__name__)

ROOT = "/model"
NO_TARGET = "(no target)"
PREDICTION, DIFF = "Prediction", "Diff against the labels"
MODES = (PREDICTION, DIFF)
RUN = "Run model"


@dataclass
class ModelServices:
    """Shared by every tab: what can be chosen, and the loaded Pipelines."""

    catalog: ModelCatalog
    pipelines: PipelineCache = field(default_factory=PipelineCache)
    eval_cache: EvalCache = field(default_factory=EvalCache)  # scene results of Evaluate tabs


@dataclass(frozen=True)
class RunResult:
    key: str
    detector: str
    relations: str
    prediction: Prediction
    objects: tuple[PredictedObject, ...]
    labels: Labels
    scene: Scene
    rgb: np.ndarray
    camera: Camera
    size: float  # viewing distance of the scene, scales arrows
    scene_view: SceneViewData
    diff: SceneDiff | None  # None when the scene has no labelled objects

    @property
    def gt_boxes(self) -> bool:
        return self.detector == GT_BOXES


class ModelPanel:
    """The tab's widgets (the ModelTab wires their events)."""

    def __init__(self, gui: viser.GuiApi, catalog: ModelCatalog) -> None:
        det_names = [e.name for e in catalog.detectors]
        rel_names = [e.name for e in catalog.relations]
        self.detector = gui.add_dropdown("Detector", options=det_names,
                                         initial_value=det_names[1] if len(det_names) > 1
                                         else det_names[0])
        self.relations = gui.add_dropdown("Relation head", options=rel_names,
                                          initial_value=rel_names[0])
        self.threshold = gui.add_slider("Score threshold", min=0.05, max=0.95, step=0.05,
                                        initial_value=SCORE_THRESHOLD)
        self.run = gui.add_button(RUN, icon=viser.Icon.PLAYER_PLAY)
        self.every_scene = gui.add_checkbox("On every scene", initial_value=False)
        self.show = gui.add_checkbox("Show in 3D", initial_value=True)
        self.mode = gui.add_dropdown("View", options=MODES, initial_value=PREDICTION)
        self.status = gui.add_markdown("Choose the models and press **Run model**.")
        self.order = gui.add_markdown("")
        self.timings = gui.add_markdown("")
        self.target = gui.add_dropdown("Target object", options=[NO_TARGET])
        self.tree = gui.add_markdown("")
        self.diff = gui.add_markdown("")
        self.image = gui.add_image(placeholder_image(text="no prediction"),
                                   label="Prediction · boxes · scores · order", format="jpeg")


class ModelTab:
    def __init__(self, client: viser.ClientHandle, store: Store, cache: SceneCache,
                 services: ModelServices, current_key: Callable[[], str | None],
                 panel: ModelPanel, editors: EditorRegistry | None = None) -> None:
        self.client = client
        self.editors = editors  # the scenes' shared editors: label changes re-diff the result
        self.store = store
        self.cache = cache
        self.services = services
        self._current_key = current_key
        self.panel = panel
        self.result: RunResult | None = None
        self.view: PredictionView | None = None
        self.diff_view: DiffView | None = None
        self.last_error: str | None = None
        self.target: int | None = None
        self._lock = threading.RLock()  # guards the fields above and the tab's /model nodes
        self._nodes: list[viser.SceneNodeHandle] = []
        self._under_preview = False  # the Robot tab's arm preview is drawn
        self._tickets = itertools.count(1)
        self._latest = 0
        self._followed: str | None = None  # the scene whose editor this tab listens to
        self._unfollow: Callable[[], None] | None = None
        self._labels_version = -1  # of the last editor event applied
        self.listeners: list[Callable[[RunResult | None], None]] = []  # told of each new result
        self._worker = ThreadPoolExecutor(max_workers=1,
                                          thread_name_prefix=f"model-{client.client_id}")
        self._wire()

    # -- commands -----------------------------------------------------------------------------
    def run(self, key: str | None = None) -> Future:
        """Predict on ``key`` (default: the shown scene) on the worker; the future gives the
        RunResult, or None when it failed (see ``last_error``) or was superseded."""
        with self._lock:
            ticket = next(self._tickets)
            self._latest = ticket
        self.panel.status.content = "Running…"
        return self._worker.submit(self._run, ticket, key or self._current_key(),
                                   self.panel.detector.value, self.panel.relations.value,
                                   float(self.panel.threshold.value))

    def scene_shown(self, key: str) -> None:
        """The session switched scene: the old prediction goes; "on every scene" runs again."""
        with self._lock:
            if self.result is not None and self.result.key != key:
                self._clear()
        if self.panel.every_scene.value:
            self.run(key)

    def set_target(self, object_id: int | None) -> None:
        """Highlight the grasp sequence of ``object_id`` (None: no target)."""
        with self._lock:
            if self.result is None:
                return
            if object_id is not None and object_id not in self.result.prediction.object_ids:
                raise ValueError(f"object {object_id} is not in the prediction")
            self.target = object_id
            self._draw()

    def shown_key(self) -> str | None:
        """The scene the session shows now."""
        return self._current_key()

    def chosen_models(self) -> tuple[ModelEntry, ModelEntry]:
        """The (detector, relation head) entries chosen in the dropdowns."""
        catalog = self.services.catalog
        return (catalog.detector(self.panel.detector.value),
                catalog.relation(self.panel.relations.value))

    def close(self) -> None:
        with self._lock:
            self._follow(None)
        self._worker.shutdown(wait=False, cancel_futures=True)

    # -- the worker ---------------------------------------------------------------------------
    def _run(self, ticket: int, key: str | None, detector: str, relations: str,
             threshold: float) -> RunResult | None:
        if key is None:
            return self._fail("No scene", "open a scene before running a model")
        t0 = time.perf_counter()
        try:
            scene, labels = self.store.load(key)
        except FormatError as exc:
            return self._fail("Cannot read the scene", str(exc))
        catalog = self.services.catalog
        try:
            det, rel = catalog.detector(detector), catalog.relation(relations)
            pipeline = self.services.pipelines.get(det, rel)
        except (CheckpointError, KeyError) as exc:
            return self._fail("Cannot load the model", str(exc).strip("'\""))
        except Exception as exc:  # a checkpoint that builds a broken model
            log.exception("loading %s / %s", detector, relations)
            return self._fail("Cannot load the model", f"{type(exc).__name__}: {exc}")
        load_ms = (time.perf_counter() - t0) * 1e3
        problem = depth_problem(pipeline, scene)
        if problem:
            return self._fail("The model needs depth", problem)
        gt = det.path is None
        if gt and not labels.objects:
            return self._fail("No boxes", f"scene {key!r} has no labelled objects to use as "
                                           "GT boxes: choose a detector")
        try:
            pred = pipeline.predict(scene, labels if gt else None, score_threshold=threshold)
            t = time.perf_counter()
            view = self.cache.get(key)
            depth = None if gt else scene.depth_m()
            objects = predicted_objects(pred, view, depth, scene.camera, gt)
            pred.timings_ms["3d"] = (time.perf_counter() - t) * 1e3
            t = time.perf_counter()
            diff = diff_prediction(labels, pred, "gt" if gt else "detected") \
                if labels.objects else None
            objects = numbered_by_labels(objects, diff)
            pred.timings_ms["diff"] = (time.perf_counter() - t) * 1e3
        except FormatError as exc:
            return self._fail("Cannot read the scene", str(exc))
        except Exception as exc:
            log.exception("model %s / %s failed on %s", detector, relations, key)
            return self._fail("The model failed", f"{type(exc).__name__}: {exc}")
        pred.timings_ms["load"] = load_ms
        result = RunResult(key, detector, relations, pred, objects, labels, scene, scene.rgb(),
                           scene.camera, view.size, view, diff)
        with self._lock:
            if ticket != self._latest or key != self._current_key():
                return None  # superseded: a newer run, or the user moved on
            self.result = result
            self.target = None
            self.last_error = None
            self._follow(key)
            self._show_result()
        return result

    def _fail(self, title: str, message: str) -> None:
        with self._lock:
            self.last_error = message
            self.panel.status.content = f"**{title}:** {escape_markdown(message)}"
        self.client.add_notification(title, message, color="red", auto_close_seconds=15.0)
        return None

    # -- drawing ------------------------------------------------------------------------------
    def _show_result(self) -> None:
        r = self.result
        assert r is not None
        pred = r.prediction
        names = {o.id: o.name for o in r.objects}
        p = self.panel
        p.target.options = [NO_TARGET] + [names[i] for i in pred.object_ids]
        p.target.value = NO_TARGET
        p.status.content = (f"**{r.relations}** on {'GT boxes' if r.gt_boxes else r.detector}"
                            f" · scene `{r.key}` · {len(pred.object_ids)} object(s)"
                            + (f"  \n{r.diff.verdict}" if r.diff is not None else ""))
        self._draw()
        self._tell(r)

    def _tell(self, result: RunResult | None) -> None:
        for listener in self.listeners:
            try:
                listener(result)
            except Exception:  # a listener's bug must not lose the prediction
                log.exception("model result listener failed")

    def relabelled(self, labels: Labels, key: str | None = None) -> None:
        """The shown scene's labels changed: diff again, no rerun. ``key``: only when the
        result is of that scene."""
        with self._lock:
            r = self.result
            if r is None or (key is not None and r.key != key) or labels == r.labels:
                return
            view = self.cache.get(r.key)
            diff = diff_prediction(labels, r.prediction, "gt" if r.gt_boxes else "detected") \
                if labels.objects else None
            self.result = replace(r, labels=labels, scene_view=view, diff=diff,
                                  objects=numbered_by_labels(r.objects, diff))
            self._show_result()

    # -- following the labels ----------------------------------------------------------------
    def _follow(self, key: str | None) -> None:
        """Listen to the editor of scene ``key`` (None: to none), so an edit or undo made
        anywhere (the Annotate tab, another browser tab, Accept here) re-diffs the result."""
        if key == self._followed:
            return
        if self._unfollow is not None:
            self._unfollow()
        self._unfollow, self._followed, self._labels_version = None, None, -1
        if key is None or self.editors is None:
            return
        try:
            editor = self.editors.get(key)
        except FormatError as exc:  # the diff still shows the labels read for the run
            log.warning("cannot follow the labels of %s: %s", key, exc)
            return
        self._unfollow = editor.subscribe(lambda event: self._labels_event(key, event))
        self._followed = key

    def _labels_event(self, key: str, event: EditorEvent) -> None:
        if event.kind == "external":  # not applied yet: the Annotate tab asks what to keep
            return
        with self._lock:
            if key != self._followed or event.version <= self._labels_version:
                return  # an older event overtaken by a newer one
            self._labels_version = event.version
        try:
            self.relabelled(event.labels, key)
        except Exception:  # e.g. the scene became unreadable; the old diff stays
            log.exception("cannot diff %s against its new labels", key)

    def _draw(self) -> None:
        r = self.result
        if r is None:
            return
        t = time.perf_counter()
        view = build_prediction_view(r.prediction, r.objects, r.rgb, r.camera, r.size,
                                     self.target)
        diff = build_diff_view(r.diff, r.labels, r.objects, r.scene_view, r.camera) \
            if r.diff is not None else None
        scene = self.client.scene
        with self.client.atomic():
            self._remove_nodes()
            visible = self.panel.show.value and not self._under_preview
            nodes = self._nodes
            nodes.append(scene.add_frame(ROOT, show_axes=False, visible=visible))
            mode = self.panel.mode.value
            nodes.append(scene.add_frame(f"{ROOT}/prediction", show_axes=False,
                                         visible=mode == PREDICTION))
            nodes.append(scene.add_frame(f"{ROOT}/diff", show_axes=False, visible=mode == DIFF))
            if len(view.box_segments):
                nodes.append(scene.add_line_segments(f"{ROOT}/prediction/boxes", view.box_segments,
                                                     view.box_colors, thickness=3.0,
                                                     thickness_units="screen"))
            if len(view.arrows):
                a = view.arrow_style
                nodes.append(scene.add_arrows(f"{ROOT}/prediction/arrows", view.arrows,
                                              view.arrow_colors,
                                              shaft_radius=0.7 * a.shaft_radius,
                                              head_radius=0.7 * a.head_radius,
                                              head_length=a.head_length))
            for k, (text, position) in enumerate(view.labels):
                nodes.append(scene.add_label(f"{ROOT}/prediction/labels/{k}", text,
                                             position=position, anchor="bottom-right",
                                             font_screen_scale=0.8))
            if diff is not None:
                self._draw_diff(diff)
            self.panel.diff.content = diff.markdown if diff is not None else \
                "_No labelled objects: nothing to compare with._"
            self.panel.image.image = view.overlay
            self.panel.order.content = view.order_line
            self.panel.tree.content = view.tree_markdown
        r.prediction.timings_ms["draw"] = (time.perf_counter() - t) * 1e3
        self.panel.timings.content = "Stages: " + timings_line(r.prediction.timings_ms)
        self.view = view
        self.diff_view = diff

    def _draw_diff(self, diff: DiffView) -> None:
        scene, nodes = self.client.scene, self._nodes
        if len(diff.arrows):
            a = diff.arrow_style
            nodes.append(scene.add_arrows(f"{ROOT}/diff/arrows", diff.arrows, diff.arrow_colors,
                                          shaft_radius=a.shaft_radius,
                                          head_radius=a.head_radius,
                                          head_length=a.head_length))
        if len(diff.box_segments):
            nodes.append(scene.add_line_segments(f"{ROOT}/diff/boxes", diff.box_segments,
                                                 diff.box_colors, thickness=4.0,
                                                 thickness_units="screen"))
        for k, (text, position, anchor) in enumerate(diff.labels):
            nodes.append(scene.add_label(f"{ROOT}/diff/labels/{k}", text, position=position,
                                         anchor=anchor, font_screen_scale=0.8))

    def set_mode(self, mode: str) -> None:
        """Show the prediction or its diff against the labels in 3D."""
        if mode not in MODES:
            raise ValueError(f"view must be one of {', '.join(MODES)}")
        with self._lock:
            if self.panel.mode.value != mode:
                self.panel.mode.value = mode
            if len(self._nodes) >= 3:
                self._nodes[1].visible = mode == PREDICTION
                self._nodes[2].visible = mode == DIFF

    def _remove_nodes(self) -> None:
        for node in reversed(self._nodes):  # children before the root that holds them
            node.remove()
        self._nodes.clear()

    def _clear(self) -> None:
        self._follow(None)
        with self.client.atomic():
            self._remove_nodes()
            self.result = self.view = self.diff_view = None
            self.target = None
            p = self.panel
            p.order.content = p.tree.content = p.timings.content = p.diff.content = ""
            p.status.content = "Scene changed: press **Run model**."
            p.target.options = [NO_TARGET]
            p.image.image = placeholder_image(text="no prediction")
        self._tell(None)

    # -- events -------------------------------------------------------------------------------
    def _wire(self) -> None:
        p = self.panel
        p.run.on_click(lambda _: self.run())
        p.threshold.on_update(lambda _: self.result is not None and not self.result.gt_boxes
                              and self.run())
        p.show.on_update(lambda e: self._set_visible(bool(e.target.value)))
        p.mode.on_update(lambda e: self.set_mode(e.target.value))
        p.target.on_update(lambda e: self._target_from_name(e.target.value))

    def _set_visible(self, visible: bool) -> None:
        with self._lock:
            if self._nodes:
                self._nodes[0].visible = visible and not self._under_preview

    def set_arm_preview(self, shown: bool) -> None:
        """The Robot tab's preview is drawn (or gone): the prediction's boxes and labels would
        float where the arm has moved objects away, so they hide while it is shown."""
        with self._lock:
            self._under_preview = shown
        self._set_visible(bool(self.panel.show.value))

    def _target_from_name(self, name: str) -> None:
        with self._lock:
            if self.result is None:
                return
            match = [o.id for o in self.result.objects if o.name == name]
            if (match[0] if match else None) != self.target:
                self.set_target(match[0] if match else None)


