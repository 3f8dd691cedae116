"""The "Evaluate" tab: score the Model tab's chosen models over a folder of scenes.

A progress bar and a Cancel button while it runs (on the tab's own worker thread, so the tab
stays responsive); then the summary metrics, plotly charts (IA by object count, AP per
category, category confusion) and the scenes worst first, filtered by error kind and object
count. Choosing a scene of the open folder shows it with the diff against its labels. Scene
results are cached by ``models.evaluate.EvalCache`` (models, folder, label version): running
again is instant, and an edited scene alone is evaluated again.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import viser

from annotator import FormatError, Store
from models.catalog import ModelEntry
from models.checkpoint import CheckpointError
from models.evaluate import ERROR_KINDS, EvalResult, evaluate_relations, models_key
from models.triage import worst_first

from .evaluate_view import (ap_figure, confusion_figure, ia_by_count_figure, key_of_row,
                            scene_row, summary_markdown)
from .model_panel import ModelServices

log = logging.getLogger(__name__)

ANY = "any"
NO_RESULTS = "(no results)"
CHOOSE = "(choose a scene)"
EVALUATE, CANCEL = "Evaluate", "Cancel"
MAX_ROWS = 200  # the dropdown of worst scenes stays usable


class EvaluatePanel:
    def __init__(self, gui: viser.GuiApi, folder: str) -> None:
        self.folder = gui.add_text("Folder", initial_value=folder)
        self.models = gui.add_markdown("")
        self.buttons = gui.add_button_group("Run", (EVALUATE, CANCEL))
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.progress_text = gui.add_markdown("Uses the models chosen in the **Model** tab.")
        self.summary = gui.add_markdown("")
        with gui.add_folder("Worst scenes"):
            self.kind = gui.add_dropdown("Error kind", options=(ANY,) + ERROR_KINDS)
            self.n_objects = gui.add_dropdown("Objects", options=[ANY])
            self.scenes = gui.add_dropdown("Open scene", options=[NO_RESULTS])
        with gui.add_folder("Charts"):
            empty = ia_by_count_figure(EvalResult({"IA_by_count": {}}))
            self.ia_chart = gui.add_plotly(empty, aspect=1.6)
            self.ap_chart = gui.add_plotly(empty, aspect=1.6)
            self.confusion_chart = gui.add_plotly(empty, aspect=1.2)


class EvaluateTab:
    def __init__(self, client: viser.ClientHandle, store: Store, services: ModelServices,
                 chosen_models: Callable[[], tuple[ModelEntry, ModelEntry]],
                 open_scene: Callable[[str], None], panel: EvaluatePanel) -> None:
        self.client = client
        self.store = store
        self.services = services
        self._chosen = chosen_models
        self._open_scene = open_scene
        self.panel = panel
        self.result: EvalResult | None = None
        self.folder: Path | None = None
        self.last_error: str | None = None
        self.progress_times: list[float] = []  # perf_counter of each progress update
        self._cancel = threading.Event()
        self._running = False
        self._lock = threading.RLock()
        self._worker = ThreadPoolExecutor(max_workers=1,
                                          thread_name_prefix=f"eval-{client.client_id}")
        self._wire()

    # -- commands -----------------------------------------------------------------------------
    def start(self, folder: str | Path | None = None) -> Future:
        """Evaluate the chosen models on ``folder`` (default: the Folder field). The future
        gives the EvalResult, or None when it could not start (see ``last_error``)."""
        folder = Path(folder if folder is not None else self.panel.folder.value).expanduser()
        with self._lock:
            if self._running:
                future: Future = Future()
                future.set_result(None)
                self._say("Already evaluating", "press Cancel first")
                return future
            self._running = True
            self._cancel.clear()
        return self._worker.submit(self._run, folder, *self._chosen())

    def cancel(self) -> None:
        """Stop after the scene being evaluated (each takes well under a second)."""
        self._cancel.set()

    def set_filter(self, kind: str = ANY, n_objects: str = ANY) -> list[str]:
        """Rows of the worst-scenes list for this error kind and object count."""
        with self._lock:
            if self.panel.kind.value != kind:
                self.panel.kind.value = kind
            if n_objects in self.panel.n_objects.options and self.panel.n_objects.value != n_objects:
                self.panel.n_objects.value = n_objects
            return self._fill_rows()

    def open(self, key: str) -> None:
        """Show scene ``key`` with the diff against its labels (open folder only)."""
        if self.folder is None or self.folder.resolve() != self.store.root.resolve():
            self._say("Scene of another folder",
                      f"serve {self.folder} (stacklens serve --scenes …) to open its scenes")
            return
        self._open_scene(key)

    def close(self) -> None:
        self._cancel.set()
        self._worker.shutdown(wait=False, cancel_futures=True)

    # -- worker -------------------------------------------------------------------------------
    def _run(self, folder: Path, detector: ModelEntry, relations: ModelEntry) -> EvalResult | None:
        try:
            try:
                store = self.store if folder.resolve() == self.store.root.resolve() \
                    else Store(folder)
                pipeline = self.services.pipelines.get(detector, relations)
            except (FormatError, CheckpointError) as exc:
                return self._say("Cannot evaluate", str(exc))
            boxes = "gt" if detector.path is None else "detected"
            title = f"{relations.name} on {detector.name}"
            self.panel.models.content = f"Models: **{title}**"
            self.progress_times = []
            self._progress(0, len(store.keys()))
            try:
                result = evaluate_relations(
                    store, pipeline, boxes, progress=False, on_progress=self._progress,
                    cancel=self._cancel, cache=self.services.eval_cache,
                    models=models_key(detector.spec, relations.spec))
            except Exception as exc:  # a model that raises mid-way
                log.exception("evaluation of %s failed", title)
                return self._say("The evaluation failed", f"{type(exc).__name__}: {exc}")
            with self._lock:
                self.result, self.folder = result, folder
                self._show(result, title)
            return result
        finally:
            with self._lock:
                self._running = False

    def _progress(self, done: int, total: int) -> None:
        self.progress_times.append(time.perf_counter())
        self.panel.progress.value = 100.0 * done / total if total else 100.0
        self.panel.progress_text.content = f"{done} / {total} scene(s)"

    def _say(self, title: str, message: str) -> None:
        self.last_error = message
        self.panel.progress_text.content = f"**{title}:** {message}"
        self.client.add_notification(title, message, color="red", auto_close_seconds=15.0)
        return None

    # -- views --------------------------------------------------------------------------------
    def _show(self, result: EvalResult, title: str) -> None:
        p = self.panel
        with self.client.atomic():
            p.summary.content = summary_markdown(result, title)
            p.ia_chart.figure = ia_by_count_figure(result)
            p.ap_chart.figure = ap_figure(result)
            p.confusion_chart.figure = confusion_figure(result)
            counts = sorted({s.n_objects for s in result.scenes})
            p.n_objects.options = [ANY] + [str(n) for n in counts]
            self._fill_rows()
            done = result.metrics["n_images"]
            p.progress_text.content = (f"cancelled after {done} scene(s)" if result.cancelled
                                       else f"{done} scene(s) evaluated")

    def _fill_rows(self) -> list[str]:
        if self.result is None:
            return []
        kind = self.panel.kind.value
        n = self.panel.n_objects.value
        scenes = worst_first(self.result.scenes, None if kind == ANY else kind,
                             None if n == ANY else int(n))
        rows = [scene_row(s) for s in scenes[:MAX_ROWS]]
        self._rows = rows
        self.panel.scenes.options = [CHOOSE] + rows if rows else [NO_RESULTS]
        return rows

    def _wire(self) -> None:
        p = self.panel

        @p.buttons.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.target.value == EVALUATE:
                self.start()
            else:
                self.cancel()

        p.kind.on_update(lambda _: self._fill_rows())
        p.n_objects.on_update(lambda _: self._fill_rows())

        @p.scenes.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is None or event.target.value in (NO_RESULTS, CHOOSE):
                return  # set by the server (a new list), not chosen by the user
            self.open(key_of_row(event.target.value))
