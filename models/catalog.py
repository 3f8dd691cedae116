"""Which models can be chosen, and loaded Pipelines kept for reuse.

The app offers detectors ("GT boxes" or a checkpoint) and relation heads (a learned checkpoint or
the geometric baseline) found among the bundled checkpoints and in any extra folder. Loading a
Pipeline takes ~0.2 s and some MB, so ``PipelineCache`` keeps the recently used ones; a
checkpoint file rewritten on disk is reloaded.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from annotator import Scene

from .checkpoint import CheckpointError, load_checkpoint
from .classifier_ensemble import ENSEMBLE_KIND
from .loading import BUNDLED, CHECKPOINT_DIR, TREES_KIND
from .pipeline import Pipeline

GT_BOXES = "GT boxes"
GEOMETRIC = "geometric"
SEGMENTS = "depth segments + classifier (bundled)"
TREES = "trees on 3D descriptors (bundled)"
OBJECT_MODEL_KINDS = ("detector", "segmenter", "classifier", ENSEMBLE_KIND)
RELATION_KINDS = ("relations", TREES_KIND)


@dataclass(frozen=True)
class ModelEntry:
    """One choice in a model dropdown. ``path`` None means the built-in option (GT boxes for a
    detector, the geometric baseline for relations)."""

    name: str  # shown in the dropdown, unique within its kind
    kind: str  # "detector" or "relations"
    path: Path | None = None

    @property
    def spec(self) -> str | None:
        """What Pipeline takes: a checkpoint path, "geometric", or None (GT boxes)."""
        if self.path is not None:
            return str(self.path)
        return GEOMETRIC if self.kind == "relations" else None


@dataclass(frozen=True)
class ModelCatalog:
    detectors: tuple[ModelEntry, ...]
    relations: tuple[ModelEntry, ...]
    problems: tuple[str, ...] = ()  # extra files not offered or unreadable, with the reason

    def detector(self, name: str) -> ModelEntry:
        return _by_name(self.detectors, name, "detector")

    def relation(self, name: str) -> ModelEntry:
        return _by_name(self.relations, name, "relation head")


def _by_name(entries: tuple[ModelEntry, ...], name: str, what: str) -> ModelEntry:
    for e in entries:
        if e.name == name:
            return e
    raise KeyError(f"no {what} named {name!r}")


def find_models(extra: Path | None = None) -> ModelCatalog:
    """The bundled models plus every ``*.pt`` under ``extra``. A file whose kind cannot be read
    is still offered in both lists (choosing it reports why it cannot be loaded), so a broken
    checkpoint is never silently hidden. A readable checkpoint of another kind (a grasp,
    shape-completion or areas network) is not offered, and ``problems`` says why."""
    detectors = [ModelEntry(GT_BOXES, "detector")]
    if (CHECKPOINT_DIR / BUNDLED["classifier"]).exists():  # the default object model
        detectors.append(ModelEntry(SEGMENTS, "detector", CHECKPOINT_DIR / BUNDLED["classifier"]))
    detectors.append(ModelEntry("detector (bundled)", "detector",
                                CHECKPOINT_DIR / BUNDLED["detector"]))
    relations = [ModelEntry(TREES, "relations", CHECKPOINT_DIR / BUNDLED["trees"])] \
        if (CHECKPOINT_DIR / BUNDLED["trees"]).exists() else []  # the default relation stage
    relations += [ModelEntry(f"{n.upper()} (bundled)", "relations", CHECKPOINT_DIR / BUNDLED[n])
                  for n in ("gsaged", "gvmrn", "vmrn")]
    relations.append(ModelEntry(GEOMETRIC, "relations"))
    problems: list[str] = []
    if extra is not None:
        for path in sorted(Path(extra).rglob("*.pt")):
            name = str(path.relative_to(extra))
            try:
                kinds = [load_checkpoint(path).kind]
            except CheckpointError as exc:
                problems.append(str(exc))
                kinds = ["detector", "relations"]
            for kind in kinds:
                if kind in OBJECT_MODEL_KINDS:
                    kind = "detector"  # the list of object models, whatever their kind
                elif kind in RELATION_KINDS:
                    kind = "relations"
                else:
                    problems.append(f"{path}: a {kind!r} checkpoint is neither an object model "
                                    "nor a relation head, so the Model tab does not offer it")
                    continue
                target = detectors if kind == "detector" else relations
                target.append(ModelEntry(name, kind, path))
    return ModelCatalog(tuple(detectors), tuple(relations), tuple(problems))


def compatibility_problem(pipeline: Pipeline) -> str | None:
    """Why a head cannot read its feature maps (a detector of another width), else None."""
    if pipeline.relation_config is None or pipeline.feature_config is None:
        return None
    want = pipeline.relation_config.in_channels
    have = pipeline.feature_config.fpn_channels
    if want != have:
        return (f"the relation head reads {want}-channel feature maps but the detector makes "
                f"{have}: they were not trained together")
    return None


def depth_problem(pipeline: Pipeline, scene: Scene) -> str | None:
    """Why ``pipeline`` cannot run on ``scene`` for lack of a depth image, else None."""
    needs = (pipeline.geometric or pipeline.trees is not None or pipeline.segmenter is not None
             or (pipeline.feature_config is not None and pipeline.feature_config.input == "rgbd")
             or (pipeline.relation_config is not None and pipeline.relation_config.depth_geometry))
    path = scene.image_path("depth")
    if needs and (path is None or not path.exists()):
        return (f"scene {scene.id!r} has no depth image, and this model needs depth "
                f"(RGB-D detector or segmenter, 3D descriptors, the relation trees or the geometric baseline): choose GT boxes "
                f"with an RGB-only model")
    return None


class PipelineCache:
    """Loaded Pipelines by (detector, relations), least recently used dropped first. Loading
    one key happens once even when two tabs ask at the same moment."""

    def __init__(self, capacity: int = 6) -> None:
        self.capacity = capacity
        self._lock = threading.Lock()
        self._entries: OrderedDict[tuple, Pipeline] = OrderedDict()
        self._loading: dict[tuple, threading.Lock] = {}

    def get(self, detector: ModelEntry, relations: ModelEntry) -> Pipeline:
        """The Pipeline for this pair; raises CheckpointError naming a file that cannot be
        loaded or a detector the head cannot read."""
        key = (detector.spec, relations.spec, _stamp(detector.path), _stamp(relations.path))
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                return self._entries[key]
            gate = self._loading.setdefault(key, threading.Lock())
        with gate:
            with self._lock:
                if key in self._entries:
                    return self._entries[key]
            pipeline = Pipeline(detector=detector.spec, relations=relations.spec)
            problem = compatibility_problem(pipeline)
            if problem:
                raise CheckpointError(f"{relations.name} with {detector.name}: {problem}")
            with self._lock:
                self._entries[key] = pipeline
                self._loading.pop(key, None)
                while len(self._entries) > self.capacity:
                    self._entries.popitem(last=False)
            return pipeline

    def cached(self, detector: ModelEntry, relations: ModelEntry) -> bool:
        key = (detector.spec, relations.spec, _stamp(detector.path), _stamp(relations.path))
        with self._lock:
            return key in self._entries


def _stamp(path: Path | None) -> int:
    if path is None:
        return 0
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return -1
