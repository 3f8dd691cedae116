"""GVMRN relation filtering (seed 000, eq. 1–2): keep a pair only when its boxes intersect or
lie within δ · image length of each other; filtered pairs are predicted no-relation."""
from __future__ import annotations

import torch
from torch import Tensor


def box_gap(a: Tensor, b: Tensor) -> Tensor:
    """Shortest distance between axis-aligned boxes (0 when they touch or intersect)."""
    dx = (torch.maximum(a[:, 0], b[:, 0]) - torch.minimum(a[:, 2], b[:, 2])).clamp(min=0)
    dy = (torch.maximum(a[:, 1], b[:, 1]) - torch.minimum(a[:, 3], b[:, 3])).clamp(min=0)
    return torch.sqrt(dx * dx + dy * dy)


def keep_pairs(boxes: Tensor, pairs: Tensor, image_size: tuple[int, int], delta: float = 0.05
               ) -> Tensor:
    """F(o_i, o_j) of eq. 2 as a boolean mask over ``pairs``; C_img is the image's longer side."""
    length = float(max(image_size))
    distance = box_gap(boxes[pairs[:, 0]], boxes[pairs[:, 1]]) / length  # L of eq. 1
    return distance <= delta
