"""GSAGED (seed 002): positional encoding of pair features, GraphSAGE sampling over pairs that
share an object with the max-pool aggregator (eq. 2), and a three-layer classifier."""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..op2l import GEOMETRY_DIM, PooledPairs


def sinusoidal(x: Tensor, n_freq: int) -> Tensor:
    """[sin(2^k π x), cos(2^k π x)] for k < n_freq, per input column."""
    freqs = (2.0 ** torch.arange(n_freq, device=x.device, dtype=x.dtype)) * math.pi
    angles = x[..., None] * freqs
    return torch.cat([angles.sin(), angles.cos()], dim=-1).flatten(1)


def pair_neighbours(pairs: Tensor) -> list[Tensor]:
    """For each pair (i, j), the other pairs that share i or j."""
    shares = ((pairs[:, None, 0] == pairs[None, :, 0]) | (pairs[:, None, 0] == pairs[None, :, 1])
              | (pairs[:, None, 1] == pairs[None, :, 0]) | (pairs[:, None, 1] == pairs[None, :, 1]))
    shares.fill_diagonal_(False)
    return [torch.nonzero(row).flatten() for row in shares]


def sample_neighbours(neigh: list[Tensor], k: int, generator: torch.Generator | None) -> Tensor:
    """(P, k) sampled neighbour indices (uniform, with replacement when fewer than k; a node
    without neighbours samples itself)."""
    out = []
    for p, nb in enumerate(neigh):
        if len(nb) == 0:
            out.append(torch.full((k,), p, dtype=torch.long))
        elif len(nb) >= k:
            out.append(nb[torch.randperm(len(nb), generator=generator)[:k]])
        else:
            out.append(nb[torch.randint(len(nb), (k,), generator=generator)])
    return torch.stack(out)


class SAGEMaxPoolLayer(nn.Module):
    """h_N = max_u σ(W_pool h_u + b);  h' = normalize(σ(W [h_v ; h_N]))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.pool = nn.Linear(dim, dim)
        self.update = nn.Linear(2 * dim, dim)

    def forward(self, h: Tensor, sampled: Tensor) -> Tensor:
        agg = torch.relu(self.pool(h))[sampled].max(dim=1).values
        return F.normalize(torch.relu(self.update(torch.cat([h, agg], dim=1))), dim=1)


class GSAGEDHead(nn.Module):
    def __init__(self, dim: int, samples: tuple[int, ...] = (8, 4), n_freq: int = 4) -> None:
        super().__init__()
        self.samples = samples
        self.n_freq = n_freq
        self.encode = nn.Linear(GEOMETRY_DIM * 2 * n_freq, dim)
        self.layers = nn.ModuleList(SAGEMaxPoolLayer(dim) for _ in samples)
        self.classifier = nn.Sequential(nn.Linear(2 * dim, dim), nn.ReLU(inplace=True),
                                        nn.Linear(dim, dim // 2), nn.ReLU(inplace=True),
                                        nn.Linear(dim // 2, 3))

    def forward(self, objects: Tensor, pair_feats: Tensor, pooled: PooledPairs,
                boxes: Tensor, image_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
        h0 = pair_feats + self.encode(sinusoidal(pooled.geometry, self.n_freq))
        neigh = pair_neighbours(pooled.pairs)
        # Training samples at random; inference is deterministic (fixed seed per call).
        gen = None if self.training else torch.Generator().manual_seed(0)
        h = h0
        for k, layer in zip(self.samples, self.layers):
            h = layer(h, sample_neighbours(neigh, k, gen).to(h.device))
        # Concatenating the encoded input keeps the pair's own evidence next to its context.
        logits = self.classifier(torch.cat([h0, h], dim=1))
        return logits, pair_feats.new_ones(len(pair_feats), dtype=bool)
