"""VMRN (seed 001): a 3-way classifier on every ordered pair's OP2L features."""
from __future__ import annotations

from torch import Tensor, nn

from ..op2l import PooledPairs


class VMRNHead(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.classifier = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, 3))

    def forward(self, objects: Tensor, pair_feats: Tensor, pooled: PooledPairs,
                boxes: Tensor, image_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
        """Logits (P, 3) and a mask of the pairs that were scored (all of them)."""
        return self.classifier(pair_feats), pair_feats.new_ones(len(pair_feats), dtype=bool)
