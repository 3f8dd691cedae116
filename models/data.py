"""Scenes as tensors for training and evaluation."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from annotator import FormatError, RelationGraph, Scene, Store

DEPTH_SCALE_M = 2.0  # depth channel = metres / 2, so a 0.4–1.6 m scene lands in 0.2–0.8


@dataclass
class SceneSample:
    key: str
    scene: Scene
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray | None  # (H, W) float32 metres, kept for RGB-D input only
    boxes: Tensor  # (n, 4) float, exclusive pixel coordinates
    labels: Tensor  # (n,) long, category index + 1 (0 = background)
    object_ids: list[int]
    instances: list[int | None]
    pair_labels: np.ndarray  # (n, n) VMRN labels

    @property
    def image(self) -> Tensor:
        """(C, H, W) float in [0, 1]; made on demand so that a training set held in memory
        takes 1–4 bytes per pixel and channel instead of 4 (1500 RGB-D scenes: 3 GB, not 7)."""
        return image_from_arrays(self.rgb, self.depth_m)


def image_from_arrays(rgb: np.ndarray, depth_m: np.ndarray | None) -> Tensor:
    """The detector's input: RGB in [0, 1], plus depth / DEPTH_SCALE_M clamped to [0, 1]."""
    image = torch.from_numpy(rgb.copy()).permute(2, 0, 1).float() / 255.0
    if depth_m is None:
        return image
    depth = torch.from_numpy(depth_m).float()[None] / DEPTH_SCALE_M
    return torch.cat([image, depth.clamp(0, 1)])


def load_sample(store: Store, key: str, categories: list[str], input_kind: str = "rgb"
                ) -> SceneSample:
    scene, labels = store.load(key)
    index = {c: k + 1 for k, c in enumerate(categories)}
    unknown = sorted({o.category for o in labels.objects} - index.keys())
    if unknown:
        raise FormatError(store.scene_dir(key) / "labels.json", "objects.category",
                          f"one of the model's categories ({', '.join(categories)}); got {unknown}")
    boxes = torch.tensor([o.bbox for o in labels.objects], dtype=torch.float32).reshape(-1, 4)
    cls = torch.tensor([index[o.category] for o in labels.objects], dtype=torch.long)
    graph = RelationGraph.from_labels(labels)
    depth = scene.depth_m() if input_kind == "rgbd" else None
    return SceneSample(key, scene, scene.rgb(), depth, boxes, cls, labels.object_ids,
                       [o.instance for o in labels.objects], graph.pair_labels())


def scan_categories(store: Store) -> list[str]:
    """Sorted category names found in a store's labels."""
    cats: set[str] = set()
    for key in store.keys():
        _, labels = store.load(key)
        cats.update(o.category for o in labels.objects)
    return sorted(cats)


def open_store(path: Path | str) -> Store:
    return Store(Path(path))
