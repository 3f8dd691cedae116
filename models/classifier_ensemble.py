"""Several crop classifiers of one vocabulary as one object model: their class probabilities
are averaged.

Two classifiers trained on different scenes err on different crops, so their mean is right
more often than either; without the mirror-image pass (``test_time_flip`` False) two members
cost what one member with its mirror costs. ``stacklens ensemble A.pt B.pt --out C.pt`` writes
one checkpoint of kind ``classifier-ensemble`` that every ``--detector`` / ``--objects``
option and the app take like a classifier.
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from .checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint, state_digest
from .crop_classifier import ClassifierConfig, CropClassifier, build_crop_classifier

ENSEMBLE_KIND = "classifier-ensemble"


class ClassifierEnsemble(nn.Module):
    """Crop classifiers sharing one config; ``forward`` gives the log of their mean class
    probabilities, so a softmax of it (what ``classify`` takes) is that mean."""

    def __init__(self, members: list[CropClassifier], test_time_flip: bool = True) -> None:
        super().__init__()
        if not members:
            raise ValueError("an ensemble needs at least one classifier")
        self.members = nn.ModuleList(members)
        self.config: ClassifierConfig = members[0].config  # the segments and crops of all
        self.test_time_flip = test_time_flip

    def forward(self, images: Tensor, features: Tensor) -> Tensor:
        probs = torch.stack([m(images, features).softmax(dim=1) for m in self.members]).mean(0)
        return probs.clamp_min(1e-12).log()


# what can classify depth segments: a classifier or an ensemble of them
CROP_CLASSIFIERS = (CropClassifier, ClassifierEnsemble)


def build_ensemble(config: dict, path: Path | str) -> ClassifierEnsemble:
    """The (untrained) ensemble a checkpoint's config describes; a config that does not fit
    is refused naming the file and the field."""
    try:
        member = ClassifierConfig(**config["member"])
        n = int(config["members"])
        flip = bool(config["test_time_flip"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: config: expected member, members and test_time_flip of "
                              f"a classifier ensemble ({exc})") from None
    if n < 1:
        raise CheckpointError(f"{path}: config: members: expected at least 1, got {n}")
    return ClassifierEnsemble([build_crop_classifier(member) for _ in range(n)], flip)


def combine_classifiers(paths: list[Path], out: Path, test_time_flip: bool = True,
                        command: str = "") -> ClassifierEnsemble:
    """Write the ensemble of the classifier checkpoints ``paths`` to ``out``. Every member
    must cut and crop segments the same way and name the same categories."""
    from .loading import build_object_model

    members, sources = [], []
    for path in paths:
        ckpt = load_checkpoint(Path(path))  # read once: the weights and the metadata
        model, config = build_object_model(ckpt, path)
        if not isinstance(model, CropClassifier):
            raise CheckpointError(f"{path}: kind: expected a crop classifier checkpoint "
                                  f"('classifier')")
        if members and config != members[0].config:
            raise CheckpointError(f"{path}: config: differs from {paths[0]}'s (an ensemble's "
                                  f"members must share categories, crops and segments)")
        members.append(model)
        sources.append({"path": str(path), "digest": state_digest(model.state_dict()),
                        "metadata": ckpt.metadata})
    ensemble = ClassifierEnsemble(members, test_time_flip)
    config = {"member": members[0].config.to_dict(), "members": len(members),
              "test_time_flip": test_time_flip}
    save_checkpoint(out, Checkpoint(ENSEMBLE_KIND, config, ensemble.state_dict(),
                                    {"command": command, "members": sources}))
    return ensemble.eval()
