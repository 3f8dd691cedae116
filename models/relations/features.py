"""The feature extractor shared by every relation head: pooled RoI maps → object vectors, and
(subject, object, union, geometry) → a pair vector, as in VMRN's OP2L branch."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..op2l import GEOMETRY_DIM, PooledPairs


class RoIEncoder(nn.Module):
    """A 1×1 channel reduction, a 3×3 conv and a linear layer over the pooled map (a light
    version of GVMRN's node embedding: 20 objects' 190 unions must encode in milliseconds on a
    CPU, and keeping the spatial layout tells "above" from "below")."""

    def __init__(self, in_channels: int, dim: int, reduced: int = 32, size: int = 7) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(in_channels, reduced, 1), nn.ReLU(inplace=True),
            nn.Conv2d(reduced, reduced, 3, padding=1), nn.ReLU(inplace=True),
            nn.Flatten(), nn.Linear(reduced * size * size, dim), nn.ReLU(inplace=True))

    def forward(self, x: Tensor) -> Tensor:
        return self.body(x)


class PairFeatures(nn.Module):
    def __init__(self, in_channels: int, dim: int, use_geometry: bool = True, size: int = 7,
                 geometry_dim: int = GEOMETRY_DIM, dropout: float = 0.0) -> None:
        super().__init__()
        self.objects = RoIEncoder(in_channels, dim, size=size)
        self.unions = RoIEncoder(in_channels, dim, size=size)
        self.use_geometry = use_geometry
        geo = 64 if use_geometry else 0
        self.geometry = nn.Sequential(nn.Linear(geometry_dim, geo), nn.ReLU(inplace=True)) \
            if use_geometry else None
        self.fuse = nn.Sequential(nn.Linear(3 * dim + geo, dim), nn.ReLU(inplace=True),
                                  nn.Dropout(dropout))

    def forward(self, pooled: PooledPairs) -> tuple[Tensor, Tensor]:
        """Object vectors (n, D) and pair vectors (P, D)."""
        obj = self.objects(pooled.objects)
        unions = self.unions(pooled.unions)[pooled.union_index]
        parts = [obj[pooled.pairs[:, 0]], obj[pooled.pairs[:, 1]], unions]
        if self.geometry is not None:
            parts.append(self.geometry(pooled.geometry))
        return obj, self.fuse(torch.cat(parts, dim=1))
