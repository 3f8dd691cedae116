"""Step 5's gate: could two same-coloured segments on either side of an occluder be one object?

Step 5 of the depth segments (``models.depth_segments.join_across_occluders``) joins two
segments that do not touch, have the same mean colour and lie behind nearer surface. That is
right for an object seen on both sides of a mug in front of it, and wrong for two boxes of one
palette on both sides of it: the twenty-eighth session found 11 of the test split's 24 merged
objects joined there. The gate asks whether the pieces could be one object, from 20
measurements of the pair (``JOIN_FEATURES``): their gap, colours, sizes, heights above the table,
footprints on the table (minimum-area rectangles of their world points) and those of their
union. It is a boosted-tree classifier (``models.flat_forest``) fitted on the candidate joins
of generated training scenes, labelled by their instance masks (``models.train_join_gate``);
a join goes ahead unless the gate's chance that the two are one object is below
``threshold``.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from annotator import Camera

from .checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from .crop_classifier import window_world_points
from .depth_segments import JoinCandidate, Pieces
from .flat_forest import FlatForest

GATE_KIND = "join-gate"
DEFAULT_THRESHOLD = 0.1  # veto a join only when the gate is fairly sure: false joins are rare

JOIN_FEATURES = (
    "gap_px", "near", "chroma_l1", "log_px_a", "log_px_b", "top_a_m", "top_b_m", "top_diff_m",
    "median_height_diff_m", "long_a_m", "long_b_m", "short_a_m", "short_b_m", "union_long_m",
    "union_short_m", "yaw_diff_deg", "fill_a", "fill_b", "depth_diff_rel", "rgb_l1",
)


@dataclass(frozen=True)
class Footprint:
    """One segment's measurements: pixels, heights above the table, and the minimum-area
    rectangle of its world points on the table plane."""

    pixels: int
    top: float  # 98th percentile of the height above the table (m)
    median: float  # median height (m)
    long: float  # the rectangle's long and short sides (m)
    short: float
    yaw: float  # the rectangle's angle, degrees modulo 90
    fill: float  # convex hull area over the rectangle's
    xy: np.ndarray  # (k, 2) float32 world x, y of its points
    mean_rgb: np.ndarray  # (3,)


def footprint(mask: np.ndarray, p: Pieces, camera: Camera) -> Footprint:
    """``mask`` on ``p``'s window; its pixels without a depth reading are left out."""
    seen = mask & (p.depth > 0)
    xy = window_world_points(seen, p.depth, camera, *p.origin)[:, :2].astype(np.float32)
    height = p.height[seen]
    mean_rgb = p.rgb[mask].reshape(-1, 3).mean(axis=0) if mask.any() else np.zeros(3)
    if len(xy) < 3:
        return Footprint(int(mask.sum()), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, xy, mean_rgb)
    _, (w, h), angle = cv2.minAreaRect(xy)
    fill = cv2.contourArea(cv2.convexHull(xy)) / max(w * h, 1e-9)
    return Footprint(int(mask.sum()), float(np.quantile(height, 0.98)), float(np.median(height)),
                     float(max(w, h)), float(min(w, h)), float(angle % 90.0), float(fill), xy,
                     mean_rgb)


def pair_features(fa: Footprint, fb: Footprint, c: JoinCandidate, depth: np.ndarray
                  ) -> np.ndarray:
    """The ``JOIN_FEATURES`` row of candidate ``c`` between segments of footprints fa, fb."""
    union = np.concatenate([fa.xy, fb.xy])
    _, (uw, uh), _ = cv2.minAreaRect(union) if len(union) >= 3 else (None, (0.0, 0.0), None)
    yaw = abs(fa.yaw - fb.yaw) % 90.0
    da, db = float(depth[c.pa]), float(depth[c.pb])
    return np.array([
        c.gap, float(c.near), c.chroma, np.log1p(fa.pixels), np.log1p(fb.pixels),
        fa.top, fb.top, abs(fa.top - fb.top), abs(fa.median - fb.median),
        fa.long, fb.long, fa.short, fb.short, max(uw, uh), min(uw, uh),
        min(yaw, 90.0 - yaw), fa.fill, fb.fill, abs(da - db) / max(da, db, 1e-6),
        float(np.abs(fa.mean_rgb - fb.mean_rgb).sum()) / 255.0], dtype=np.float64)


def candidate_rows(labels: np.ndarray, p: Pieces, camera: Camera,
                   candidates: list[JoinCandidate]) -> np.ndarray:
    """(len(candidates), 20) rows; each segment is measured once."""
    cache: dict[int, Footprint] = {}

    def of(segment: int) -> Footprint:
        if segment not in cache:
            cache[segment] = footprint(labels == segment, p, camera)
        return cache[segment]

    rows = [pair_features(of(c.a), of(c.b), c, p.depth) for c in candidates]
    return np.array(rows, dtype=np.float64).reshape(-1, len(JOIN_FEATURES))


@dataclass
class JoinGate:
    """A binary forest over ``JOIN_FEATURES``: its sigmoid is the chance of one object."""

    forest: FlatForest
    threshold: float = DEFAULT_THRESHOLD

    def __post_init__(self) -> None:
        if len(self.forest.baseline) != 1:
            raise ValueError("join gate: a binary forest (one output) is expected")
        if self.forest.values_read > len(JOIN_FEATURES):
            raise ValueError(f"join gate: the trees read {self.forest.values_read} values, a "
                             f"candidate has {len(JOIN_FEATURES)}")

    def digest(self) -> str:
        """SHA-1 of the trees and the threshold: equal digests, the same joins (a cache key for
        examples cut with this gate)."""
        h = hashlib.sha1(repr(self.threshold).encode())
        for name, value in sorted(self.forest.to_arrays().items()):
            h.update(name.encode())
            h.update(np.ascontiguousarray(np.asarray(value)).tobytes())
        return h.hexdigest()

    def p_same(self, rows: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.forest.raw_scores(rows)[:, 0]))

    def joins(self, labels: np.ndarray, p: Pieces, camera: Camera,
              candidates: list[JoinCandidate]) -> list[bool]:
        """Step 5's call for each candidate: join unless the gate says two objects."""
        if not candidates:
            return []
        return (self.p_same(candidate_rows(labels, p, camera, candidates))
                >= self.threshold).tolist()


def save_join_gate(path: Path, gate: JoinGate, metadata: dict) -> None:
    state = {name: torch.as_tensor(np.asarray(value))
             for name, value in gate.forest.to_arrays().items()}
    config = {"features": list(JOIN_FEATURES), "threshold": gate.threshold}
    save_checkpoint(Path(path), Checkpoint(GATE_KIND, config, state, metadata),
                    half=False)  # split thresholds must stay exact


def load_join_gate(path: Path | str) -> JoinGate:
    """A ``stacklens train join-gate`` checkpoint; another kind, or one measured on other
    features, is refused naming the file."""
    ckpt = load_checkpoint(Path(path), GATE_KIND)
    features = ckpt.config.get("features")
    if features != list(JOIN_FEATURES):
        raise CheckpointError(f"{path}: config: features: expected {list(JOIN_FEATURES)}, "
                              f"got {features!r}")
    try:
        forest = FlatForest.from_arrays({k: v.numpy() for k, v in ckpt.state_dict.items()})
        threshold = float(ckpt.config.get("threshold", DEFAULT_THRESHOLD))
        return JoinGate(forest, threshold)
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: {exc}") from None
