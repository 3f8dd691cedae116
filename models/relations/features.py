"""The feature extractor shared by every relation head: pooled RoI maps → object vectors, and
(subject, object, union, geometry) → a pair vector, as in VMRN's OP2L branch."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..op2l import GEOMETRY_DIM, PooledPairs


class RoIEncoder(nn.Module):
    """Two 3×3 convs, global average pooling and a linear layer (GVMRN's node embedding)."""

    def __init__(self, in_channels: int, dim: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(in_channels, 128, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(128, 128, 3, padding=1), nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(128, dim), nn.ReLU(inplace=True))

    def forward(self, x: Tensor) -> Tensor:
        return self.body(x)


class PairFeatures(nn.Module):
    def __init__(self, in_channels: int, dim: int, use_geometry: bool = True) -> None:
        super().__init__()
        self.objects = RoIEncoder(in_channels, dim)
        self.unions = RoIEncoder(in_channels, dim)
        self.use_geometry = use_geometry
        geo = 64 if use_geometry else 0
        self.geometry = nn.Sequential(nn.Linear(GEOMETRY_DIM, geo), nn.ReLU(inplace=True)) \
            if use_geometry else None
        self.fuse = nn.Sequential(nn.Linear(3 * dim + geo, dim), nn.ReLU(inplace=True))

    def forward(self, pooled: PooledPairs) -> tuple[Tensor, Tensor]:
        """Object vectors (n, D) and pair vectors (P, D)."""
        obj = self.objects(pooled.objects)
        parts = [obj[pooled.pairs[:, 0]], obj[pooled.pairs[:, 1]], self.unions(pooled.unions)]
        if self.geometry is not None:
            parts.append(self.geometry(pooled.geometry))
        return obj, self.fuse(torch.cat(parts, dim=1))
