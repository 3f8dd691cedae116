"""Build models from checkpoints (and find the bundled ones)."""
from __future__ import annotations

from pathlib import Path

from torchvision.models.detection import FasterRCNN

from .checkpoint import CheckpointError, load_checkpoint, load_state_strict
from .detector import DetectorConfig, build_detector
from .relations import RelationConfig, RelationNet

CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"
BUNDLED = {"detector": "detector.pt", "vmrn": "vmrn.pt", "gvmrn": "gvmrn.pt", "gsaged": "gsaged.pt",
           "completion": "completion.pt", "areas": "areas.pt"}
DEFAULT_RELATIONS = "gsaged"


def bundled(name: str) -> Path:
    return CHECKPOINT_DIR / BUNDLED[name]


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


def load_detector(path: Path | str) -> tuple[FasterRCNN, DetectorConfig]:
    ckpt = load_checkpoint(Path(path), "detector")
    config = _config(DetectorConfig, ckpt.config, Path(path))
    model = build_detector(config)
    load_state_strict(model, ckpt, path)
    return model.eval(), config


def load_relations(path: Path | str) -> tuple[RelationNet, RelationConfig, dict]:
    ckpt = load_checkpoint(Path(path), "relations")
    config = _config(RelationConfig, ckpt.config, Path(path))
    try:
        model = RelationNet(config)
    except ValueError as exc:
        raise CheckpointError(f"{path}: config: {exc}") from None
    load_state_strict(model, ckpt, path)
    return model.eval(), config, ckpt.metadata
