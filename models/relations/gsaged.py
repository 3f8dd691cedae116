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


def pair_neighbours(pairs: Tensor) -> Tensor:
    """(P, P) bool: pair (i, j) neighbours every other pair that shares i or j."""
    a, b = pairs[:, 0], pairs[:, 1]
    shares = ((a[:, None] == a[None, :]) | (a[:, None] == b[None, :])
              | (b[:, None] == a[None, :]) | (b[:, None] == b[None, :]))
    shares.fill_diagonal_(False)
    return shares


def sample_neighbours(shares: Tensor, k: int, generator: torch.Generator | None) -> Tensor:
    """(P, k) neighbour indices sampled uniformly, without replacement while a node has enough
    neighbours and with replacement after that; a node without neighbours samples itself."""
    P = len(shares)
    weights = shares.float()
    lonely = weights.sum(1) == 0
    weights[lonely, torch.nonzero(lonely).flatten()] = 1.0
    keys = torch.rand(P, P, generator=generator).masked_fill(weights == 0, -1.0)
    first = keys.topk(min(k, P), dim=1).indices
    extra = torch.multinomial(weights, k, replacement=True, generator=generator)
    picked = extra.clone()
    valid = weights.gather(1, first) > 0
    picked[:, :first.shape[1]] = torch.where(valid, first, extra[:, :first.shape[1]])
    return picked


class SAGEMaxPoolLayer(nn.Module):
    """h_N = max_u σ(W_pool h_u + b);  h' = normalize(σ(W [h_v ; h_N]))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.pool = nn.Linear(dim, dim)
        self.update = nn.Linear(2 * dim, dim)

    def forward(self, h: Tensor, sampled: Tensor) -> Tensor:
        # amax: the same maximum as max(dim=1) without computing argmax indices (5–10× faster)
        agg = torch.relu(self.pool(h))[sampled].amax(dim=1)
        return F.normalize(torch.relu(self.update(torch.cat([h, agg], dim=1))), dim=1)


class GSAGEDHead(nn.Module):
    def __init__(self, dim: int, samples: tuple[int, ...] = (8, 4), n_freq: int = 4,
                 geometry_dim: int = GEOMETRY_DIM) -> None:
        super().__init__()
        self.samples = samples
        self.n_freq = n_freq
        self.encode = nn.Linear(geometry_dim * 2 * n_freq, dim)
        self.layers = nn.ModuleList(SAGEMaxPoolLayer(dim) for _ in samples)
        self.classifier = nn.Sequential(nn.Linear(2 * dim, dim), nn.ReLU(inplace=True),
                                        nn.Linear(dim, dim // 2), nn.ReLU(inplace=True),
                                        nn.Linear(dim // 2, 3))

    def forward(self, objects: Tensor, pair_feats: Tensor, pooled: PooledPairs,
                boxes: Tensor, image_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
        h0 = pair_feats + self.encode(sinusoidal(pooled.geometry, self.n_freq))
        # sampled on the CPU with the CPU generator on any device: same draws, exact resume
        neigh = pair_neighbours(pooled.pairs.cpu())
        # Training samples at random; inference is deterministic (fixed seed per call).
        gen = None if self.training else torch.Generator().manual_seed(0)
        h = h0
        for k, layer in zip(self.samples, self.layers):
            h = layer(h, sample_neighbours(neigh, k, gen).to(h.device))
        # Concatenating the encoded input keeps the pair's own evidence next to its context.
        logits = self.classifier(torch.cat([h0, h], dim=1))
        return logits, pair_feats.new_ones(len(pair_feats), dtype=bool)
