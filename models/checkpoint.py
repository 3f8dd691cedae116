"""Checkpoints: a state dict, the config that rebuilds the module, and metadata.

Loaded with ``torch.load(weights_only=True)``: a checkpoint file is data, never code.
"""
from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from annotator.atomic import write_bytes_atomic

FORMAT = "stacklens.checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, of another kind, or does not fit the model."""


@dataclass
class Checkpoint:
    kind: str  # "detector" or "relations"
    config: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    metadata: dict[str, Any] = field(default_factory=dict)


def _stored(state_dict: dict[str, torch.Tensor], half: bool = True) -> dict[str, torch.Tensor]:
    """Tensors as a checkpoint stores them: on the CPU, floating ones as float16 when ``half``."""
    return {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).cpu()
            for k, v in state_dict.items()}


def state_digest(state_dict: dict[str, torch.Tensor], half: bool = True) -> str:
    """SHA-1 of the weights as a checkpoint stores them: equal digests, identical files'
    weights (a loaded checkpoint's float32 state gives the digest of what was saved)."""
    h = hashlib.sha1()
    for k, v in sorted(_stored(state_dict, half).items()):
        h.update(k.encode())
        h.update(str(v.dtype).encode())
        h.update(v.contiguous().view(-1).view(torch.uint8).numpy().tobytes() if v.numel() else b"")
    return h.hexdigest()


def save_checkpoint(path: Path, ckpt: Checkpoint, half: bool = True) -> None:
    """Write atomically; floating tensors are stored as float16 when ``half`` (bundled
    checkpoints stay small) and restored to float32 on load."""
    state = _stored(ckpt.state_dict, half)
    payload = {"format": FORMAT, "kind": ckpt.kind, "config": ckpt.config, "state_dict": state,
               "metadata": ckpt.metadata}
    buf = io.BytesIO()
    torch.save(payload, buf)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, buf.getvalue())


def load_checkpoint(path: Path, kind: str | None = None) -> Checkpoint:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt or unsafe files
        raise CheckpointError(f"{path}: not a readable StackLens checkpoint ({exc.__class__.__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format: expected {FORMAT!r} (a file saved by stacklens train)")
    if kind is not None and payload.get("kind") != kind:
        raise CheckpointError(f"{path}: kind: expected a {kind} checkpoint, got {payload.get('kind')!r}")
    # float16 (how weights are stored) back to float32; float64 (the trees' thresholds) stays
    state = {k: (v.float() if v.is_floating_point() and v.dtype != torch.float64 else v)
             for k, v in payload["state_dict"].items()}
    return Checkpoint(payload["kind"], payload["config"], state, payload.get("metadata", {}))


def load_state_strict(module: torch.nn.Module, ckpt: Checkpoint, path: Path | str) -> None:
    """Load weights, turning a shape or key mismatch into a clear message."""
    try:
        module.load_state_dict(ckpt.state_dict, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()
        detail = "; ".join(line.strip() for line in first[1:4]) or first[0]
        raise CheckpointError(f"{path}: weights do not fit the model built from its config ({detail})"
                              ) from None
