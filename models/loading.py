"""Build models from checkpoints (and find the bundled ones)."""
from __future__ import annotations

from pathlib import Path

from torchvision.models.detection import FasterRCNN

from .checkpoint import CheckpointError, load_checkpoint, load_state_strict
from .classifier_ensemble import ENSEMBLE_KIND, ClassifierEnsemble, build_ensemble
from .crop_classifier import ClassifierConfig, CropClassifier, build_crop_classifier
from .detector import DetectorConfig, build_detector
from .relations import RelationConfig, RelationNet
from .relations.trees import (SCENE_CONTEXT_DIM, SECOND_PREFIX, TreeEnsemble, TreeRelations,
                             row_width)
from .segmenter import Segmenter, SegmenterConfig, build_segmenter

CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"
BUNDLED = {"detector": "detector.pt", "segmenter": "segmenter.pt", "classifier": "classifier.pt", "vmrn": "vmrn.pt",
           "gvmrn": "gvmrn.pt", "gsaged": "gsaged.pt", "completion": "completion.pt",
           "areas": "areas.pt", "merge": "merge.pt", "trees": "trees.pt",
           "join-gate": "join_gate.pt"}
# relation heads that come bundled, by the name the command line and Pipeline take
BUNDLED_RELATIONS = ("vmrn", "gvmrn", "gsaged", "trees")
TREES_KIND = "relation-trees"  # checkpoint kind of models.train_trees
DEFAULT_RELATIONS = "trees"  # the relation trees: best on every val set (model card)


def bundled(name: str) -> Path:
    return CHECKPOINT_DIR / BUNDLED[name]


def merge_net_path(merge: Path | str | None) -> Path | None:
    """The checkpoint a merge-step name means: "bundled", a path, or None / "none" / "rule"
    (the rule merge: no checkpoint)."""
    if merge in (None, "none", "rule"):
        return None
    return bundled("merge") if merge == "bundled" else Path(merge)


def load_named_merge_net(merge: Path | str | None):
    """The depth segments' learned merge step (``models.segment_merge.MergeNet``) named as
    for ``merge_net_path``; None for the rule merge, also when none is bundled (as before
    there was one)."""
    path = merge_net_path(merge)
    if path is None or (merge == "bundled" and not path.exists()):
        return None
    from .segment_merge import load_merge_net

    return load_merge_net(path)


def join_gate_path(gate: Path | str | None) -> Path | None:
    """The checkpoint a join-gate name means: "bundled", a path, or None / "none" (step 5
    joins every candidate behind a common occluder, as before there was a gate)."""
    if gate in (None, "none"):
        return None
    return bundled("join-gate") if gate == "bundled" else Path(gate)


def load_named_join_gate(gate: Path | str | None):
    """Step 5's gate (``models.join_gate.JoinGate``) named as for ``join_gate_path``; None
    without one, also when none is bundled."""
    path = join_gate_path(gate)
    if path is None or (gate == "bundled" and not path.exists()):
        return None
    from .join_gate import load_join_gate

    return load_join_gate(path)


def load_join_gate_for(gate: Path | str | None, merge_net):
    """The gate named as for ``join_gate_path``, for training on segments cut with
    ``merge_net``; refused without the learned merge, whose segments it judges."""
    if join_gate_path(gate) is None:
        return None
    if merge_net is None:
        raise ValueError("join_gate: the gate judges the learned merge's segments; give "
                         "merge too")
    return load_named_join_gate(gate)


def bundled_object_model() -> Path:
    """The bundled depth segments + crop classifier when there is one, else the bundled
    segmenter when there is one, else the bundled box detector."""
    for name in ("classifier", "segmenter"):
        if (CHECKPOINT_DIR / BUNDLED[name]).exists():
            return CHECKPOINT_DIR / BUNDLED[name]
    return bundled("detector")


def training_detector(recorded: str | None, relations_path: Path) -> Path:
    """The detector a relation head was trained on: the recorded path if it exists, else a
    file of that name next to the head, else among the bundled checkpoints."""
    if recorded in (None, "bundled"):
        return bundled("detector")
    name = Path(recorded).name
    for candidate in (Path(recorded), Path(relations_path).parent / name, CHECKPOINT_DIR / name):
        if candidate.exists():
            return candidate
    return Path(recorded)  # load_detector names the missing file


def _config(cls, data: dict, path: Path):
    try:
        return cls(**data)
    except TypeError as exc:
        raise CheckpointError(f"{path}: config: does not describe a {cls.__name__} ({exc})") from None


def build_object_model(ckpt, path: Path | str):
    """The object model of a checkpoint already read (``load_object_model`` reads it)."""
    if ckpt.kind == "segmenter":
        config = _config(SegmenterConfig, ckpt.config, Path(path))
        model = build_segmenter(config)
    elif ckpt.kind == "classifier":
        config = _config(ClassifierConfig, ckpt.config, Path(path))
        model = build_crop_classifier(config)
    elif ckpt.kind == ENSEMBLE_KIND:
        model = build_ensemble(ckpt.config, path)
        config = model.config
    elif ckpt.kind == "detector":
        config = _config(DetectorConfig, ckpt.config, Path(path))
        model = build_detector(config)
    else:
        raise CheckpointError(f"{path}: kind: expected a detector, segmenter, classifier or "
                              f"{ENSEMBLE_KIND} checkpoint, got {ckpt.kind!r}")
    load_state_strict(model, ckpt, path)
    return model.eval(), config


def load_detector(path: Path | str) -> tuple[FasterRCNN, DetectorConfig]:
    return build_object_model(load_checkpoint(Path(path), "detector"), path)


def load_segmenter(path: Path | str) -> tuple[Segmenter, SegmenterConfig]:
    return build_object_model(load_checkpoint(Path(path), "segmenter"), path)


def load_object_model(path: Path | str
                      ) -> tuple[FasterRCNN | Segmenter | CropClassifier | ClassifierEnsemble,
                                 DetectorConfig | SegmenterConfig | ClassifierConfig]:
    """The object model of a checkpoint: a box detector, a segmenter or a crop classifier or
    an ensemble of them (with its depth segments), whichever it holds."""
    return build_object_model(load_checkpoint(Path(path)), path)


def load_relations(path: Path | str) -> tuple[RelationNet, RelationConfig, dict]:
    return _build_relations(load_checkpoint(Path(path), "relations"), path)


def load_relation_stage(path: Path | str
                        ) -> tuple[RelationNet | TreeRelations, RelationConfig | dict, dict]:
    """The relation model of a checkpoint, a learned head or relation trees, whichever it
    holds (the file is read once)."""
    ckpt = load_checkpoint(Path(path))
    if ckpt.kind == TREES_KIND:
        return _build_trees(ckpt, path)
    if ckpt.kind != "relations":
        raise CheckpointError(f"{path}: kind: expected a relations or {TREES_KIND} checkpoint, "
                              f"got {ckpt.kind!r}")
    return _build_relations(ckpt, path)


def _build_relations(ckpt, path: Path | str) -> tuple[RelationNet, RelationConfig, dict]:
    config = _config(RelationConfig, ckpt.config, Path(path))
    try:
        model = RelationNet(config)
    except ValueError as exc:
        raise CheckpointError(f"{path}: config: {exc}") from None
    load_state_strict(model, ckpt, path)
    return model.eval(), config, ckpt.metadata


def load_relation_trees(path: Path | str) -> tuple[TreeRelations, dict, dict]:
    """A ``stacklens train relations --arch trees`` checkpoint: the trees, config, metadata."""
    return _build_trees(load_checkpoint(Path(path), TREES_KIND), path)


def _build_trees(ckpt, path: Path | str) -> tuple[TreeRelations, dict, dict]:
    try:
        arrays = {k: v.numpy() for k, v in ckpt.state_dict.items()}
        trees = TreeEnsemble.from_arrays({k: v for k, v in arrays.items()
                                          if not k.startswith(SECOND_PREFIX)})
        second = {k[len(SECOND_PREFIX):]: v for k, v in arrays.items()
                  if k.startswith(SECOND_PREFIX)}
        second = TreeEnsemble.from_arrays(second) if second else None
        near_dm = ckpt.config.get("near_dm")
        near_dm = None if near_dm is None else float(near_dm)
        vocabulary = ckpt.config.get("categories", [])
        if not isinstance(vocabulary, list) or not all(isinstance(c, str) for c in vocabulary):
            raise ValueError("config: categories: expected a list of category names")
        width = row_width(vocabulary)
        if ckpt.config.get("row_dim") != width or trees.values_read > width:
            raise ValueError(f"config: row_dim: expected trees on {width}-value rows "
                             f"(this StackLens, {len(vocabulary)} categories), "
                             f"got {ckpt.config.get('row_dim')!r}")
        if second is not None and second.values_read > width + SCENE_CONTEXT_DIM:
            raise ValueError(f"second pass: reads {second.values_read} values, rows have "
                             f"{width + SCENE_CONTEXT_DIM}")
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    return TreeRelations(trees, near_dm, tuple(vocabulary), second), ckpt.config, ckpt.metadata

