"""Object Pairing Pooling Layer (OP2L, VMRN): pooled features of every object and of the
union box of every ordered pair, plus a spatial encoding of each pair, from shared feature maps.

One forward pass pools all pairs of an image as a mini-batch; gradients from the relation
head flow back through RoIAlign into the feature maps.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn
from torchvision.ops import MultiScaleRoIAlign


def ordered_pairs(n: int, device=None) -> Tensor:
    """(n·(n−1), 2) indices (i, j), i ≠ j, row-major."""
    idx = torch.arange(n, device=device)
    i, j = torch.meshgrid(idx, idx, indexing="ij")
    keep = i != j
    return torch.stack([i[keep], j[keep]], dim=1)


def union_boxes(boxes: Tensor, pairs: Tensor) -> Tensor:
    a, b = boxes[pairs[:, 0]], boxes[pairs[:, 1]]
    return torch.cat([torch.minimum(a[:, :2], b[:, :2]), torch.maximum(a[:, 2:], b[:, 2:])], dim=1)


GEOMETRY_DIM = 13


def pair_geometry(boxes: Tensor, pairs: Tensor, image_size: tuple[int, int]) -> Tensor:
    """Spatial descriptor of each ordered pair (P, 13): both boxes normalised by the image size,
    the object's centre offset and log size ratio relative to the subject, and their IoU."""
    h, w = image_size
    scale = boxes.new_tensor([w, h, w, h])
    s, o = boxes[pairs[:, 0]], boxes[pairs[:, 1]]
    sw, sh = (s[:, 2] - s[:, 0]).clamp(min=1), (s[:, 3] - s[:, 1]).clamp(min=1)
    ow, oh = (o[:, 2] - o[:, 0]).clamp(min=1), (o[:, 3] - o[:, 1]).clamp(min=1)
    dx = ((o[:, 0] + o[:, 2]) - (s[:, 0] + s[:, 2])) / 2 / sw
    dy = ((o[:, 1] + o[:, 3]) - (s[:, 1] + s[:, 3])) / 2 / sh
    ix = (torch.minimum(s[:, 2], o[:, 2]) - torch.maximum(s[:, 0], o[:, 0])).clamp(min=0)
    iy = (torch.minimum(s[:, 3], o[:, 3]) - torch.maximum(s[:, 1], o[:, 1])).clamp(min=0)
    inter = ix * iy
    iou = inter / (sw * sh + ow * oh - inter)
    rel = torch.stack([dx.clamp(-5, 5), dy.clamp(-5, 5), torch.log(ow / sw), torch.log(oh / sh),
                       iou], dim=1)
    return torch.cat([s / scale, o / scale, rel], dim=1)


@dataclass
class PooledPairs:
    """OP2L output for one image with n boxes and P requested ordered pairs."""

    objects: Tensor  # (n, C, S, S)
    unions: Tensor  # (U, C, S, S), one per unordered pair
    union_index: Tensor  # (P,) row of ``unions`` for each ordered pair (i, j) and (j, i) alike
    pairs: Tensor  # (P, 2)
    geometry: Tensor  # (P, G)

    def pair_unions(self) -> Tensor:
        return self.unions[self.union_index]

    def subset(self, keep: Tensor) -> "PooledPairs":
        """Only the pairs where ``keep`` (P,) is True (the pooled maps stay as they are)."""
        return replace(self, union_index=self.union_index[keep], pairs=self.pairs[keep],
                       geometry=self.geometry[keep])

    def with_pair_table(self, table: Tensor) -> "PooledPairs":
        """Append per-pair descriptors from an (n, n, D) table (e.g. depth geometry)."""
        extra = table[self.pairs[:, 0], self.pairs[:, 1]].to(self.geometry)
        return replace(self, geometry=torch.cat([self.geometry, extra], dim=1))


def unordered_index(pairs: Tensor) -> tuple[Tensor, Tensor]:
    """Unique unordered pairs (U, 2) with i < j, and for each ordered pair its row among them."""
    lo = torch.minimum(pairs[:, 0], pairs[:, 1])
    hi = torch.maximum(pairs[:, 0], pairs[:, 1])
    unique, inverse = torch.unique(torch.stack([lo, hi], 1), dim=0, return_inverse=True)
    return unique, inverse


class ObjectPairPooling(nn.Module):
    """Pools each object box once and each union box once (the union of (i, j) is that of
    (j, i)); ``pairs`` restricts pooling to some pairs, e.g. after GVMRN's filtering."""

    def __init__(self, feature_names: list[str], output_size: int = 7, sampling_ratio: int = 1):
        super().__init__()
        self.roi_align = MultiScaleRoIAlign(feature_names, output_size, sampling_ratio)

    def forward(self, features: dict[str, Tensor], boxes: list[Tensor],
                image_sizes: list[tuple[int, int]], pairs: list[Tensor] | None = None
                ) -> list[PooledPairs]:
        if pairs is None:
            pairs = [ordered_pairs(len(b), b.device) for b in boxes]
        unordered = [unordered_index(p) for p in pairs]
        rois = [torch.cat([b, union_boxes(b, u)]) for b, (u, _) in zip(boxes, unordered)]
        pooled = self.roi_align(features, rois, image_sizes)
        out, start = [], 0
        for b, p, (u, inv), size in zip(boxes, pairs, unordered, image_sizes):
            n, m = len(b), len(u)
            chunk = pooled[start:start + n + m]
            start += n + m
            out.append(PooledPairs(chunk[:n], chunk[n:], inv, p, pair_geometry(b, p, size)))
        return out
