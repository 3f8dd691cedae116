"""The Model tab's pair tools and model-assisted labelling.

- **Pair**: choose a pair of predicted objects (wrong ones first, named by their diff kind),
  see the Grad-CAM heat map of the head's relation beside the pair's union box, or accept the
  predicted edge for that pair into the labels.
- **Labelling**: "Accept prediction" copies the predicted objects and/or relations into the
  labels; "Undo" takes the last edit back (both through the scene's shared SceneEditor, so the
  Annotate tab and every other tab see it and Ctrl+Z undoes it too). "Most uncertain first"
  ranks the unlabelled scenes by the model's mean pair entropy, with a progress bar and a
  Cancel (which keeps the ranking of the scenes scored so far).

Heavy work (Grad-CAM, ranking) runs on worker threads, never in a viser callback.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import viser

from annotator import FormatError
from models.assist import accept_edge, accept_prediction
from models.checkpoint import CheckpointError
from models.gradcam import UNION_SIZE, PairHeatmap, pair_gradcam, union_crop, union_views
from models.pair_evidence import PairEvidence, pair_evidence, relation_phrase
from models.uncertainty import mean_pair_entropy, most_uncertain_first

from .editors import EditorRegistry
from .image_views import placeholder_image
from .model_panel import ModelTab, RunResult

log = logging.getLogger(__name__)

NO_PAIR = "(no pair)"
ACCEPT_MODES = {"objects and relations": (True, True), "relations only": (False, True),
                "objects only": (True, False)}
NO_RANKING = "(press Most uncertain first)"
CHOOSE = "(choose a scene)"
MAX_RANKED = 300  # scenes scored per ranking (each takes one model run)
RANK, CANCEL = "Most uncertain first", "Cancel"


def pair_options(result: RunResult) -> dict[str, tuple[int, int]]:
    """Dropdown text → (a, b) prediction ids for every pair of predicted objects; pairs the
    diff marks wrong come first, named with their kind."""
    names = {o.id: o.name for o in result.objects}
    kinds: dict[frozenset, str] = {}
    if result.diff is not None:
        for p in result.diff.pairs:
            a, b = p.detections
            if a is not None and b is not None:
                kinds[frozenset((a, b))] = p.kind
    ids = result.prediction.object_ids
    pairs = [(a, b) for k, a in enumerate(ids) for b in ids[k + 1:]]
    pairs.sort(key=lambda ab: kinds.get(frozenset(ab), "correct") == "correct")
    out = {}
    for a, b in pairs:
        kind = kinds.get(frozenset((a, b)))
        out[f"{names[a]} · {names[b]}" + (f" — {kind}" if kind and kind != "correct" else "")] = (a, b)
    return out


class AssistPanel:
    def __init__(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Pair", expand_by_default=True):
            self.pair = gui.add_dropdown("Pair", options=[NO_PAIR])
            self.pair_actions = gui.add_button_group("Pair actions",
                                                     ("Show heatmap", "Accept this edge"))
            self.heatmap_text = gui.add_markdown("")
            blank = placeholder_image(224, 224, "union box")
            self.union_image = gui.add_image(blank, label="Union box", format="jpeg")
            self.heatmap_image = gui.add_image(blank, label="Grad-CAM of the relation",
                                               format="jpeg")
        with gui.add_folder("Labelling", expand_by_default=True):
            self.accept_mode = gui.add_dropdown("Accept", options=tuple(ACCEPT_MODES))
            self.accept = gui.add_button_group("Labels", ("Accept prediction", "Undo"))
            self.ranking = gui.add_button_group("Ranking", (RANK, CANCEL))
            self.uncertain_progress = gui.add_progress_bar(0.0, animated=False)
            self.uncertain_text = gui.add_markdown("")
            self.uncertain = gui.add_dropdown("Unlabelled scenes", options=[NO_RANKING])


class ModelAssist:
    def __init__(self, client: viser.ClientHandle, model: ModelTab, editors: EditorRegistry,
                 open_scene: Callable[[str], None], panel: AssistPanel) -> None:
        self.client = client
        self.model = model
        self.editors = editors
        self._open_scene = open_scene
        self.panel = panel
        self.pairs: dict[str, tuple[int, int]] = {}
        self.heatmap: PairHeatmap | None = None
        self.evidence: PairEvidence | None = None  # the trees' reading of the last pair
        self.ranking: list[tuple[str, float]] = []
        self.ranking_cancelled = False  # the last ranking stopped early (Cancel)
        self.ranking_progress_times: list[float] = []  # perf_counter of each progress update
        self.last_error: str | None = None
        self._cancel_ranking = threading.Event()
        self._lock = threading.RLock()
        self._worker = ThreadPoolExecutor(max_workers=1,
                                          thread_name_prefix=f"assist-{client.client_id}")
        model.listeners.append(self._result_changed)
        self._wire()

    # -- pair ---------------------------------------------------------------------------------
    def show_heatmap(self, pair: tuple[int, int] | None = None) -> Future:
        """Grad-CAM of the chosen pair (prediction ids) on the worker; the future gives the
        PairHeatmap or None (the reason is notified)."""
        return self._worker.submit(self._heatmap, pair or self._chosen_pair())

    def accept_edge(self, pair: tuple[int, int] | None = None) -> bool:
        """Set the labels' relation of the chosen pair to the predicted one (one edit)."""
        pair = pair or self._chosen_pair()
        r = self.model.result
        if r is None or pair is None:
            return self._fail("Nothing to accept", "run a model and choose a pair first")
        names = {o.id: o.name for o in r.objects}
        return self._edit(f"accept the predicted edge {names[pair[0]]} · {names[pair[1]]}",
                          lambda labels: accept_edge(labels, r.prediction, r.gt_boxes, *pair))

    # -- labelling ----------------------------------------------------------------------------
    def accept_prediction(self, mode: str | None = None) -> bool:
        """Copy the prediction into the labels as one undoable edit."""
        mode = mode or self.panel.accept_mode.value
        objects, relations = ACCEPT_MODES[mode]
        r = self.model.result
        if r is None:
            return self._fail("Nothing to accept", "run a model first")
        return self._edit(f"accept the prediction of {r.relations} ({mode})",
                          lambda labels: accept_prediction(labels, r.prediction, r.gt_boxes,
                                                           objects, relations))

    def undo(self) -> bool:
        r = self.model.result
        key = r.key if r is not None else self.model.shown_key()
        if key is None:
            return False
        try:
            editor = self.editors.get(key)
        except FormatError as exc:
            return self._fail("Cannot undo", str(exc))
        if not editor.can_undo:
            return self._fail("Nothing to undo", f"scene {key!r} has no edit to undo")
        self.model.relabelled(editor.undo(), key)  # also heard through the editor
        return True

    def rank_uncertain(self) -> Future:
        """Score the unlabelled scenes with the chosen models and list them most uncertain
        first (mean pair entropy); the future gives [(key, entropy)] (after Cancel: of the
        scenes scored until then)."""
        self._cancel_ranking.clear()
        return self._worker.submit(self._rank)

    def cancel_ranking(self) -> None:
        """Stop the ranking after the scene being scored (one model run)."""
        self._cancel_ranking.set()

    def close(self) -> None:
        self._cancel_ranking.set()
        self._worker.shutdown(wait=False, cancel_futures=True)

    # -- workers ------------------------------------------------------------------------------
    def _heatmap(self, pair: tuple[int, int] | None) -> PairHeatmap | None:
        r = self.model.result
        if r is None or pair is None:
            self._fail("No pair", "run a model and choose a pair first")
            return None
        ids = r.prediction.object_ids
        i, j = ids.index(pair[0]), ids.index(pair[1])
        try:
            det, rel = self.model.chosen_models()
            pipeline = self.model.services.pipelines.get(det, rel)
            instances = None
            if r.gt_boxes:
                by_id = {o.id: o.instance for o in r.labels.objects}
                instances = [by_id.get(k) for k in ids]
            if pipeline.trees is not None:  # no pixels looked at: show what they read
                return self._evidence(r, pair, i, j, instances, bool(pipeline.trees.vocabulary))
            heat = pair_gradcam(pipeline, r.scene, r.prediction.boxes, i, j, instances)
        except (ValueError, CheckpointError, FormatError) as exc:
            self._fail("No heat map", str(exc))
            return None
        except Exception as exc:
            log.exception("Grad-CAM failed")
            self._fail("No heat map", f"{type(exc).__name__}: {exc}")
            return None
        crop, overlay = union_views(r.rgb, heat)
        names = {o.id: o.name for o in r.objects}
        a, b = names[pair[0]], names[pair[1]]
        relation = relation_phrase(heat.relation, a, b)
        with self._lock:
            self.heatmap = heat
            p = self.panel
            with self.client.atomic():
                p.union_image.image = crop
                p.heatmap_image.image = overlay
                p.heatmap_text.content = (f"**{relation}** (p = {heat.probability:.2f}, "
                                          f"{r.relations}); red = what the head looked at")
        return heat

    def _rank(self) -> list[tuple[str, float]]:
        store = self.model.store
        try:
            det, rel = self.model.chosen_models()
            pipeline = self.model.services.pipelines.get(det, rel)
        except (CheckpointError, KeyError) as exc:
            return self._fail("Cannot rank", str(exc)) or []
        keys = [k for k in store.keys() if store.summary(k).status == "unlabeled"][:MAX_RANKED]
        if det.path is None:
            return self._fail("Cannot rank", "unlabelled scenes have no boxes: choose a "
                                             "detector, not GT boxes") or []
        scores: dict[str, float] = {}
        self.ranking_progress_times = []
        self._ranking_progress(0, len(keys))
        cancelled = False
        for n, key in enumerate(keys, 1):
            if self._cancel_ranking.is_set():
                cancelled = True
                break
            try:
                scene, _ = store.load(key)
                scores[key] = mean_pair_entropy(pipeline.predict(scene).pair_probs)
            except Exception as exc:  # one bad scene must not end the ranking
                log.warning("cannot score %s: %s", key, exc)
            self._ranking_progress(n, len(keys))
        ranking = [(k, scores[k]) for k in most_uncertain_first(scores)]
        with self._lock:
            self.ranking, self.ranking_cancelled = ranking, cancelled
            rows = [f"{k} · entropy {h:.3f}" for k, h in ranking]
            self.panel.uncertain.options = [CHOOSE] + rows if rows else [NO_RANKING]
            if cancelled:
                text = (f"cancelled after {len(scores)} of {len(keys)} scene(s): "
                        f"{len(ranking)} ranked, most uncertain first")
            elif ranking:
                text = f"{len(ranking)} unlabelled scene(s), most uncertain first"
            else:
                text = "no unlabelled scenes in this folder"
            self.panel.uncertain_text.content = text
        return ranking

    def _ranking_progress(self, done: int, total: int) -> None:
        self.ranking_progress_times.append(time.perf_counter())
        self.panel.uncertain_progress.value = 100.0 * done / total if total else 100.0
        self.panel.uncertain_text.content = f"scoring {done} / {total} unlabelled scene(s)…"

    # -- helpers ------------------------------------------------------------------------------
    def _edit(self, description: str, fn) -> bool:
        r = self.model.result
        try:
            labels = self.editors.get(r.key).apply(description, fn)
        except (ValueError, FormatError) as exc:  # RelationError names the cycle
            return self._fail("Not accepted", str(exc))
        except Exception as exc:  # ExternalChangeError and the like: say it, keep serving
            return self._fail("Not accepted", str(exc))
        self.model.relabelled(labels, r.key)  # a no-op once the editor's event redrew it
        self.client.add_notification("Labels updated", description.capitalize()
                                     + " — undo with Undo or Ctrl+Z in the Annotate tab.",
                                     color="green", auto_close_seconds=6.0)
        return True

    def _chosen_pair(self) -> tuple[int, int] | None:
        return self.pairs.get(self.panel.pair.value)

    def _evidence(self, r: RunResult, pair: tuple[int, int], i: int, j: int,
                  instances: list[int | None] | None, read_categories: bool) -> None:
        """The relation trees' reading of the pair (their 3D descriptors) beside its union
        crop, where a learned head shows its Grad-CAM."""
        names = {o.id: o.name for o in r.objects}
        a, b = names[pair[0]], names[pair[1]]
        evidence = pair_evidence(r.scene, r.prediction, i, j, (a, b), instances,
                                 read_categories)
        crop = union_crop(r.rgb, evidence.union_box)
        with self._lock:
            self.heatmap = None
            self.evidence = evidence
            p = self.panel
            with self.client.atomic():
                p.union_image.image = crop
                p.heatmap_image.image = placeholder_image(UNION_SIZE, UNION_SIZE,
                                                          "trees: no heat map")
                p.heatmap_text.content = (
                    f"**{relation_phrase(evidence.relation, a, b)}** (p = {evidence.probability:.2f}, "
                    f"{r.relations}). The trees look at no "
                    f"pixels; what they read:\n\n" + "\n".join(f"- {line}" for line in evidence.lines))
        return None

    def _fail(self, title: str, message: str) -> bool:
        self.last_error = message
        self.client.add_notification(title, message, color="red", auto_close_seconds=15.0)
        return False

    def _result_changed(self, result: RunResult | None) -> None:
        with self._lock:
            self.pairs = pair_options(result) if result is not None else {}
            self.evidence = None
            self.panel.pair.options = list(self.pairs) or [NO_PAIR]
            self.heatmap = None
            blank = placeholder_image(224, 224, "union box")
            self.panel.union_image.image = blank
            self.panel.heatmap_image.image = blank
            self.panel.heatmap_text.content = ""

    def _wire(self) -> None:
        p = self.panel

        @p.pair_actions.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.target.value == "Show heatmap":
                self.show_heatmap()
            else:
                self.accept_edge()

        @p.accept.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.target.value == "Undo":
                self.undo()
            else:
                self.accept_prediction()

        @p.ranking.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.target.value == RANK:
                self.rank_uncertain()
            else:
                self.cancel_ranking()

        @p.uncertain.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and event.target.value not in (CHOOSE, NO_RANKING):
                self._open_scene(event.target.value.split(" · ", 1)[0])
