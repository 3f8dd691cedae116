"""RelationNet: OP2L → shared pair features → one of the relation heads, built by a factory."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import Tensor, nn

from ..depth_geometry import CLOSEST, DEPTH_GEOMETRY_DIM
from ..op2l import GEOMETRY_DIM, ObjectPairPooling, PooledPairs, ordered_pairs
from .filtering import keep_pairs
from .features import PairFeatures
from .gsaged import GSAGEDHead
from .gvmrn import GVMRNHead
from .vmrn import VMRNHead

ARCHS = ("vmrn", "gvmrn", "gsaged")


@dataclass
class RelationConfig:
    arch: str = "vmrn"
    in_channels: int = 128  # channels of the shared feature maps (the detector's FPN)
    feature_names: list[str] = field(default_factory=lambda: ["0", "1", "2"])
    pooled_size: int = 7
    dim: int = 256
    use_geometry: bool = True
    # Append the depth image's 3D pair descriptors (models.depth_geometry) to the 2D ones.
    # False for checkpoints made before it existed, whose configs lack the field.
    depth_geometry: bool = False
    dropout: float = 0.0  # on the fused pair vectors, training only
    filter_delta: float = 0.05  # GVMRN relation filtering
    samples: list[int] = field(default_factory=lambda: [8, 4])  # GSAGED neighbours per layer
    # Pairs whose closest points are this far apart or more (decimetres, either direction; the
    # descriptor is clipped at 1.0 = 10 cm) are no relation without being pooled or scored:
    # nothing rests on an object it does not touch, and at 20 objects ~70 % of the pairs are
    # that far apart. None: every pair is scored (checkpoints made before it existed).
    near_dm: float | None = None

    @property
    def geometry_dim(self) -> int:
        return GEOMETRY_DIM + (DEPTH_GEOMETRY_DIM if self.depth_geometry else 0)

    def to_dict(self) -> dict:
        return asdict(self)


def build_head(config: RelationConfig) -> nn.Module:
    if config.arch == "vmrn":
        return VMRNHead(config.dim)
    if config.arch == "gvmrn":
        return GVMRNHead(config.dim, config.filter_delta)
    if config.arch == "gsaged":
        return GSAGEDHead(config.dim, tuple(config.samples), geometry_dim=config.geometry_dim)
    raise ValueError(f"relation arch must be one of {', '.join(ARCHS)}, got {config.arch!r}")


@dataclass
class PairOutput:
    pairs: Tensor  # (P, 2) ordered pairs (i, j)
    logits: Tensor  # (P, 3) over [FATHER, CHILD, NOREL] of i with respect to j
    scored: Tensor  # (P,) False for pairs a filter decided without the network


class RelationNet(nn.Module):
    def __init__(self, config: RelationConfig) -> None:
        super().__init__()
        self.config = config
        self.op2l = ObjectPairPooling(config.feature_names, config.pooled_size)
        self.features = PairFeatures(config.in_channels, config.dim, config.use_geometry,
                                     config.pooled_size, config.geometry_dim, config.dropout)
        self.head = build_head(config)

    def candidate_pairs(self, boxes: Tensor, image_size: tuple[int, int]) -> Tensor:
        """Ordered pairs worth pooling: all of them, or for GVMRN those kept by filtering."""
        pairs = ordered_pairs(len(boxes), boxes.device)
        if self.config.arch == "gvmrn":
            pairs = pairs[keep_pairs(boxes, pairs, image_size, self.config.filter_delta)]
        return pairs

    @property
    def filters_far_pairs(self) -> bool:
        return self.config.near_dm is not None and self.config.depth_geometry

    def near(self, pairs: Tensor, closest: Tensor, n: int) -> Tensor:
        """(P,) True for the pairs to score: all, or with ``near_dm`` those whose objects come
        closer than it (the smaller of the two directions; a pair whose converse is not among
        ``pairs`` is judged by its own distance)."""
        if not self.filters_far_pairs:
            return torch.ones(len(pairs), dtype=torch.bool, device=pairs.device)
        m = torch.full((n, n), float("inf"), device=closest.device)
        m[pairs[:, 0], pairs[:, 1]] = closest.float()
        both = torch.minimum(m, m.T)[pairs[:, 0], pairs[:, 1]]
        return both < self.config.near_dm

    def select_pooled(self, pooled: PooledPairs, n: int) -> tuple[PooledPairs, Tensor]:
        """The pooled pairs ``near`` keeps (pair geometry must hold the depth descriptors), and
        the mask over the input pairs."""
        if not self.filters_far_pairs:  # the geometry may not hold depth descriptors
            return pooled, torch.ones(len(pooled.pairs), dtype=torch.bool, device=pooled.pairs.device)
        keep = self.near(pooled.pairs, pooled.geometry[:, GEOMETRY_DIM + CLOSEST], n)
        return (pooled if bool(keep.all()) else pooled.subset(keep)), keep

    def forward(self, features: dict[str, Tensor], boxes: list[Tensor],
                image_sizes: list[tuple[int, int]], depth_tables: list[Tensor] | None = None
                ) -> list[PairOutput]:
        """Pair logits for every ordered pair of each image; pairs removed by filtering are
        never pooled and come back as confident no-relation with ``scored`` False.
        ``depth_tables``: each image's (n, n, D) depth descriptors, required when the config
        has ``depth_geometry``."""
        candidates = [self.candidate_pairs(b, s) for b, s in zip(boxes, image_sizes)]
        if self.config.depth_geometry and depth_tables is None:
            raise ValueError("this relation head uses depth geometry: pass depth_tables "
                             "(models.depth_geometry.depth_geometry_table per image)")
        if self.filters_far_pairs:  # dropped before pooling: that is where the time goes
            candidates = [c[self.near(c, t[c[:, 0], c[:, 1], CLOSEST].to(c.device), len(b))]
                          for c, t, b in zip(candidates, depth_tables, boxes)]
        pooled = self.op2l(features, boxes, image_sizes, candidates)
        if self.config.depth_geometry:
            pooled = [p.with_pair_table(t) for p, t in zip(pooled, depth_tables)]
        return [self.expand(self.forward_pooled(p, b, s), len(b))
                for p, b, s in zip(pooled, boxes, image_sizes)]

    @staticmethod
    def expand(out: "PairOutput", n: int) -> "PairOutput":
        """Scatter the scored candidate pairs back onto all n(n−1) ordered pairs."""
        pairs = ordered_pairs(n, out.logits.device)
        logits = out.logits.new_zeros(len(pairs), 3)
        logits[:, 2] = 20.0
        scored = torch.zeros(len(pairs), dtype=torch.bool, device=logits.device)
        if len(out.pairs):
            rows = out.pairs[:, 0] * (n - 1) + out.pairs[:, 1] - (out.pairs[:, 1] > out.pairs[:, 0]).long()
            logits[rows] = out.logits
            scored[rows] = out.scored
        return PairOutput(pairs, logits, scored)

    def forward_pooled(self, pooled, boxes: Tensor, image_size: tuple[int, int]) -> PairOutput:
        if len(boxes) < 2 or len(pooled.pairs) == 0:
            empty = boxes.new_zeros(0, 3)
            return PairOutput(pooled.pairs, empty, empty.new_zeros(0, dtype=torch.bool))
        objects, pair_feats = self.features(pooled)
        logits, scored = self.head(objects, pair_feats, pooled, boxes, image_size)
        return PairOutput(pooled.pairs, logits, scored)


def pair_probabilities(output: PairOutput, n: int) -> Tensor:
    """(n, n, 3) softmax probabilities of every ordered pair (diagonal: no relation)."""
    probs = torch.zeros(n, n, 3, dtype=torch.float32)
    probs[..., 2] = 1.0
    if len(output.pairs):
        p = torch.softmax(output.logits.detach().float(), dim=1).cpu()
        probs[output.pairs[:, 0].cpu(), output.pairs[:, 1].cpu()] = p
    return probs
