"""GVMRN (seed 000): relation filtering, then a graph of object nodes and two directed relation
nodes per kept pair, updated by two GCN layers (eq. 4–5), relation nodes classified."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..op2l import PooledPairs
from .filtering import keep_pairs


def normalized_adjacency(n_obj: int, kept_pairs: Tensor) -> Tensor:
    """D^-1/2 A D^-1/2 over [objects | relation nodes]; relation node r = (i, j) links to i, j."""
    n = n_obj + len(kept_pairs)
    A = torch.zeros(n, n, device=kept_pairs.device)
    r = torch.arange(len(kept_pairs), device=kept_pairs.device) + n_obj
    for col in (0, 1):
        A[r, kept_pairs[:, col]] = 1
        A[kept_pairs[:, col], r] = 1
    deg = A.sum(1).clamp(min=1)
    d = deg.rsqrt()
    return d[:, None] * A * d[None, :]


class GCNLayer(nn.Module):
    """x_i ← ReLU(x_i + Σ_j Â_ij x_j W_type(i)), separate weights for object and relation nodes."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.w_obj = nn.Linear(dim, dim, bias=False)
        self.w_rel = nn.Linear(dim, dim, bias=False)

    def forward(self, x: Tensor, adj: Tensor, n_obj: int) -> Tensor:
        msg = adj @ x
        upd = torch.cat([self.w_obj(msg[:n_obj]), self.w_rel(msg[n_obj:])])
        return torch.relu(x + upd)


class GVMRNHead(nn.Module):
    def __init__(self, dim: int, delta: float = 0.05, layers: int = 2) -> None:
        super().__init__()
        self.delta = delta
        self.layers = nn.ModuleList(GCNLayer(dim) for _ in range(layers))
        self.classifier = nn.Linear(dim, 3)

    def forward(self, objects: Tensor, pair_feats: Tensor, pooled: PooledPairs,
                boxes: Tensor, image_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
        keep = keep_pairs(boxes, pooled.pairs, image_size, self.delta)
        logits = pair_feats.new_zeros(len(pair_feats), 3)
        logits[:, 2] = 20.0  # filtered-out pairs: no relation
        if keep.any():
            kept = pooled.pairs[keep]
            x = torch.cat([objects, pair_feats[keep]])
            adj = normalized_adjacency(len(objects), kept)
            for layer in self.layers:
                x = layer(x, adj, len(objects))
            logits = logits.clone()
            logits[keep] = self.classifier(x[len(objects):])
        return logits, keep
