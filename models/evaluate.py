"""``stacklens eval relations``: run a Pipeline over a folder of scenes and score it with the
reference metrics (mAP, OR, OP, IA, IA by object count, Rel., per-class precision/recall), plus
the error analysis: AP per category, a category confusion matrix, recall of objects regardless
of class, and relation errors by kind and cause (models.diff).

Each scene is scored on its own (``SceneResult``) and the totals are summed from the scene
results, so per-scene output, a cache of scene results and the totals always agree. The API is
usable from the app: a progress callback, a cancel event checked between scenes, results
streamed per scene, and an ``EvalCache`` keyed by (models, folder, scene, label version).
"""
from __future__ import annotations

import hashlib
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from annotator import FormatError, RelationError, RelationGraph, Store
from annotator.native_format import LABELS_FILE

from .diff import CAUSES, class_agnostic_match, diff_prediction, match_to_labels
from .loading import (BUNDLED_RELATIONS, DEFAULT_RELATIONS, bundled, bundled_object_model,
                      join_gate_path, merge_net_path)
from .metrics import (ImageRelationResult, RelationMetrics, detection_map, gt_pair_class_counts,
                      score_image_relations)
from .pipeline import Pipeline

MISSED = "(missed)"  # confusion column: a labelled object no detection covers
BACKGROUND = "(background)"  # confusion row: a detection covering no labelled object
ERROR_KINDS = ("redundant", "missing", "reversed", "missed_objects", "unmatched_detections")


@dataclass(frozen=True)
class SceneResult:
    """One scene's evaluation: what ``--per-scene`` writes, and what the totals are summed from."""

    key: str
    n_objects: int
    errors: dict[str, int]  # counts by kind (models.diff)
    errors_by_cause: dict[str, int]
    correct: bool  # the whole tree right, as IA counts it
    verdict: str
    ms: float
    # for the totals
    relation: ImageRelationResult
    gt_class_counts: dict[int, int]
    rel_hits: int  # unordered GT pairs right with GT boxes (Rel.)
    rel_pairs: int
    detections: tuple | None  # (boxes, scores, categories) above the low threshold, for mAP
    ground_truth: tuple  # (boxes, categories)
    category_pairs: tuple[tuple[str, str], ...]  # (true or BACKGROUND, predicted or MISSED)
    found_any_class: int  # labelled objects covered by a detection of any class

    def to_json(self) -> dict:
        return {"key": self.key, "n_objects": self.n_objects, "errors": self.errors,
                "correct": self.correct, "errors_by_cause": self.errors_by_cause,
                "verdict": self.verdict, "ms": round(self.ms, 2)}


@dataclass(frozen=True)
class SceneFailure:
    """A scene that could not be evaluated (bad labels or files): named, never a crash."""

    key: str
    error: str

    def to_json(self) -> dict:
        return {"key": self.key, "error": self.error}


@dataclass
class EvalResult:
    metrics: dict
    scenes: list[SceneResult] = field(default_factory=list)
    failures: list[SceneFailure] = field(default_factory=list)
    cancelled: bool = False

    def per_scene_lines(self) -> list[dict]:
        return [s.to_json() for s in self.scenes] + [f.to_json() for f in self.failures]

    def table(self) -> str:
        m = self.metrics
        fmt = lambda v: "—" if v is None else f"{100 * v:6.2f}"  # noqa: E731
        lines = [f"images: {m['n_images']}   boxes: {m['boxes']}   relations: {m['relations']}",
                 f"mAP {fmt(m['mAP'])}   OR {fmt(m['OR'])}   OP {fmt(m['OP'])}   "
                 f"IA {fmt(m['IA'])}   Rel. {fmt(m['Rel'])}   ({m['ms_per_image']:.1f} ms/image)",
                 "IA by object count: " + "  ".join(f"{k}: {fmt(v).strip()}"
                                                    for k, v in m["IA_by_count"].items())]
        lines.append("per class      precision  recall   n_gt")
        for name, pc in m["per_class"].items():
            lines.append(f"  {name:<12} {fmt(pc['precision'])}   {fmt(pc['recall'])}  {pc['n_gt']:>5}")
        if m["AP_per_category"] is not None:
            lines.append(f"objects found at IoU > 0.5, any class: {fmt(m['recall_any_class']).strip()}"
                         f" %  ({m['n_objects']} labelled)")
            lines.append("AP per category: " + "  ".join(
                f"{c}: {fmt(v).strip()}" for c, v in m["AP_per_category"].items()))
            lines += _confusion_lines(m["category_confusion"])
        e = m["relation_errors"]
        lines.append("relation errors: " + "  ".join(f"{k} {e['by_kind'][k]}"
                                                     for k in ERROR_KINDS))
        lines.append("  by cause: " + "  ".join(f"{c} {n}" for c, n in e["by_cause"].items()))
        if m["n_failed"]:
            lines.append(f"scenes not evaluated: {m['n_failed']} (see the per-scene output)")
        if m["cancelled"]:
            lines.append("cancelled: totals over the scenes evaluated so far")
        return "\n".join(lines)


def _confusion_lines(confusion: dict[str, dict[str, int]]) -> list[str]:
    cols = sorted({c for row in confusion.values() for c in row} - {MISSED}) + [MISSED]
    width = max([len(c) for c in cols] + [len(r) for r in confusion] + [5])
    out = ["category confusion (rows: labelled, columns: detected, IoU > 0.5 any class)",
           " " * (width + 2) + " ".join(f"{c:>{width}}" for c in cols)]
    for row in sorted(confusion, key=lambda r: (r == BACKGROUND, r)):
        out.append(f"  {row:<{width}}" + " ".join(f"{confusion[row].get(c, 0):>{width}}"
                                                  for c in cols))
    return out


# -- cache -----------------------------------------------------------------------------------
def label_version(store: Store, key: str) -> str:
    """A fingerprint of the scene's label files: labels.json's bytes and instances.png's size
    and modification time. An edit changes it; nothing else does."""
    if key not in store:  # also refuses keys that are not plain folder names
        raise FormatError(store.root / str(key), "scene.json", "an existing scene")
    folder = store.root / key
    h = hashlib.sha1()
    labels = folder / LABELS_FILE
    h.update(labels.read_bytes() if labels.exists() else b"")
    masks = folder / "instances.png"
    if masks.exists():
        st = masks.stat()
        h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()


def _checkpoint_path(name: Path | str | None) -> Path | None:
    if name is None or name == "geometric":
        return None
    if name == "bundled":
        return bundled_object_model()
    if name in BUNDLED_RELATIONS:
        return bundled(str(name))
    return Path(name)


def models_key(detector: Path | str | None = "bundled", relations: Path | str = DEFAULT_RELATIONS,
               merge: Path | str | None = "bundled", join_gate: Path | str | None = "bundled"
               ) -> str:
    """A cache key for the models ``Pipeline(detector, relations, merge=…, join_gate=…)``
    loads: their paths with the checkpoint files' size and modification time, so a retrained
    checkpoint is a new key."""
    parts = []
    for name, path in ((detector, _checkpoint_path(detector)),
                       (relations, _checkpoint_path(relations)), (merge, merge_net_path(merge)),
                       (join_gate, join_gate_path(join_gate))):
        if path is None or not path.exists():
            parts.append(str(name))
        else:
            st = path.stat()
            parts.append(f"{path.resolve()}:{st.st_size}:{st.st_mtime_ns}")
    return "|".join(parts)


class EvalCache:
    """Scene results kept in memory, keyed by (models, folder, boxes, scene, label version).
    Thread-safe; re-evaluating unchanged scenes is a dictionary look-up."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._results: dict[tuple, SceneResult] = {}

    def get(self, key: tuple) -> SceneResult | None:
        with self._lock:
            return self._results.get(key)

    def put(self, key: tuple, result: SceneResult) -> None:
        with self._lock:
            self._results[key] = result

    def __len__(self) -> int:
        with self._lock:
            return len(self._results)


# -- one scene -------------------------------------------------------------------------------
def evaluate_scene(key: str, scene, labels, pipeline: Pipeline, boxes: str = "detected"
                   ) -> SceneResult:
    gt_boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
    gt_cats = [o.category for o in labels.objects]
    R = RelationGraph.from_labels(labels).pair_labels()
    t = time.perf_counter()
    pred = pipeline.predict(scene, labels if boxes == "gt" else None)
    ms = (time.perf_counter() - t) * 1e3
    diff = diff_prediction(labels, pred, boxes)
    match = match_to_labels(labels, pred, boxes)
    relation = score_image_relations(pred.pair_labels, match, R)
    rel_hits = rel_pairs = 0
    category_pairs: list[tuple[str, str]] = []
    found = len(gt_cats)
    if boxes == "gt":
        if len(R) >= 2:
            iu = np.triu_indices(len(R), 1)
            rel_hits, rel_pairs = int((pred.pair_labels[iu] == R[iu]).sum()), len(iu[0])
    else:
        agnostic = class_agnostic_match(labels, pred)
        covered = {int(g): d for d, g in enumerate(agnostic) if g >= 0}
        found = len(covered)
        for g, cat in enumerate(gt_cats):
            category_pairs.append((cat, pred.categories[covered[g]] if g in covered else MISSED))
        for d in np.flatnonzero(agnostic < 0):
            category_pairs.append((BACKGROUND, pred.categories[d]))
    return SceneResult(key, len(gt_cats), diff.errors(), diff.errors_by_cause, diff.correct,
                       diff.verdict, ms, relation, gt_pair_class_counts(R), rel_hits, rel_pairs,
                       pred.all_detections if boxes == "detected" else None, (gt_boxes, gt_cats),
                       tuple(category_pairs), found)


# -- totals ----------------------------------------------------------------------------------
def summarize(results: Sequence[SceneResult], boxes: str, relations: str, n_failed: int = 0,
              cancelled: bool = False) -> dict:
    """The totals of ``results``: the metrics JSON of ``stacklens eval relations``."""
    rel = RelationMetrics()
    for r in results:
        rel.tp += r.relation.tp
        rel.fp += r.relation.fp
        rel.ngt_pairs += r.n_objects * (r.n_objects - 1) // 2
        rel.images += 1
        rel.correct += int(r.correct)
        slot = rel.by_count.setdefault(r.n_objects, [0, 0])
        slot[0] += int(r.correct)
        slot[1] += 1
        for k, n in r.relation.confusion.items():
            rel.confusion[k] = rel.confusion.get(k, 0) + n
        for c, n in r.gt_class_counts.items():
            rel.gt_class_counts[c] += n
    n_objects = sum(r.n_objects for r in results)
    mAP = aps = confusion = recall = None
    if boxes == "detected":
        categories = sorted({c for r in results for c in r.ground_truth[1]})
        mAP, aps = detection_map([r.detections for r in results],
                                 [r.ground_truth for r in results], categories)
        aps = {c: float(v) for c, v in aps.items()}
        confusion = {}
        for r in results:
            for true, predicted in r.category_pairs:
                row = confusion.setdefault(true, {})
                row[predicted] = row.get(predicted, 0) + 1
        recall = sum(r.found_any_class for r in results) / n_objects if n_objects else 0.0
    rel_pairs = sum(r.rel_pairs for r in results)
    by_kind = Counter()
    by_cause = Counter()
    for r in results:
        by_kind.update(r.errors)
        by_cause.update(r.errors_by_cause)
    return {
        "mAP": mAP, "OR": rel.OR, "OP": rel.OP, "IA": rel.IA, "IA_by_count": rel.ia_by_count(),
        "Rel": (sum(r.rel_hits for r in results) / rel_pairs if rel_pairs else 0.0)
        if boxes == "gt" else None,
        "per_class": rel.per_class(), "n_images": len(results),
        "ms_per_image": sum(r.ms for r in results) / max(1, len(results)),
        "boxes": boxes, "relations": relations,
        # error analysis
        "n_objects": n_objects, "AP_per_category": aps, "category_confusion": confusion,
        "recall_any_class": recall,
        "relation_errors": {"by_kind": {k: by_kind.get(k, 0) for k in ERROR_KINDS},
                            "by_cause": {c: by_cause.get(c, 0) for c in CAUSES}},
        "n_correct": rel.correct, "n_failed": n_failed, "cancelled": cancelled,
    }


def _scene_or_failure(store: Store, key: str, pipeline: Pipeline, boxes: str,
                      cache: EvalCache | None, run_key: tuple) -> SceneResult | SceneFailure:
    """One scene's result, from the cache when its labels are unchanged; a bad scene is a
    SceneFailure naming the file, never an exception."""
    try:
        cache_key = run_key + (key, label_version(store, key)) if cache is not None else None
        item = cache.get(cache_key) if cache is not None else None
        if item is None:
            scene, labels = store.load(key)
            item = evaluate_scene(key, scene, labels, pipeline, boxes)
            if cache is not None:
                cache.put(cache_key, item)
        return item
    except (FormatError, RelationError, OSError) as exc:
        return SceneFailure(key, str(exc))


def _unless_cancelled(work: Callable[[], SceneResult | SceneFailure],
                      cancel: threading.Event | None) -> SceneResult | SceneFailure | None:
    """``work()``, or None as soon as ``cancel`` is set (polled every 50 ms): a cancelled run
    returns at once, and the scene in flight finishes on its worker thread (its result still
    goes to the cache) instead of holding the caller for a whole inference."""
    if cancel is None:
        return work()
    out: dict = {}
    finished = threading.Event()

    def run() -> None:
        try:
            out["result"] = work()
        except BaseException as exc:  # re-raised in the caller's thread
            out["error"] = exc
        finally:
            finished.set()

    threading.Thread(target=run, name="eval-scene", daemon=True).start()
    while not finished.wait(0.05):
        if cancel.is_set():
            return None
    if "error" in out:
        raise out["error"]
    return out["result"]


def evaluate_relations(store: Store, pipeline: Pipeline, boxes: str = "detected",
                       limit: int | None = None, progress: bool = True, *,
                       keys: Sequence[str] | None = None,
                       on_progress: Callable[[int, int], None] | None = None,
                       on_scene: Callable[[SceneResult | SceneFailure], None] | None = None,
                       cancel: threading.Event | None = None,
                       cache: EvalCache | None = None, models: str | None = None) -> EvalResult:
    """Score ``pipeline`` on the scenes of ``store`` (``keys``, default all; ``limit`` the first
    N). ``boxes="gt"`` feeds ground-truth boxes to the relation stage (then mAP is undefined and
    Rel. is the pair accuracy).

    ``on_progress(done, total)`` and ``on_scene(result)`` are called after every scene;
    ``cancel`` is polled while a scene runs (every 50 ms), and a cancelled run returns at once
    with the totals of the scenes finished so far and ``cancelled=True``. With ``cache`` (and
    ``models``, a key naming the models, e.g. ``models_key(...)``), scenes whose labels are
    unchanged are not run again.
    """
    if boxes not in ("gt", "detected"):
        raise ValueError("boxes must be 'gt' or 'detected'")
    if boxes == "detected" and pipeline.detector is None:
        raise ValueError("detected boxes need a detector")
    if cache is not None and not models:
        raise ValueError("a cache needs a models key (models_key(...))")
    keys = list(store.keys() if keys is None else keys)
    keys = keys[:limit] if limit else keys
    folder = str(store.root.resolve())
    results: list[SceneResult] = []
    failures: list[SceneFailure] = []
    cancelled = False
    bar = tqdm(keys, desc=f"eval ({boxes} boxes)", unit="scene", file=sys.stderr,
               disable=not progress)
    for done, key in enumerate(bar, start=1):
        if cancel is not None and cancel.is_set():
            cancelled = True
            break
        item = _unless_cancelled(lambda key=key: _scene_or_failure(store, key, pipeline, boxes, cache,
                                                           (models, folder, boxes)), cancel)
        if item is None:
            cancelled = True
            break
        (results if isinstance(item, SceneResult) else failures).append(item)
        if on_scene is not None:
            on_scene(item)
        if on_progress is not None:
            on_progress(done, len(keys))
    bar.close()
    name = pipeline.relations_name
    metrics = summarize(results, boxes, name, len(failures), cancelled)
    return EvalResult(metrics, results, failures, cancelled)
