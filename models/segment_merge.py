"""A learned merge step for the depth segments: which touching pieces are one object.

The rule merge (``depth_segments``: depth-continuous border, same mean chromaticity) cannot
tell a white box from the white plate it stands on, or two blue cans stacked: their
chromaticities are the same. This small network decides per pair of touching pieces from 22
measured features — colour, brightness and chromaticity differences, the border's length,
depth continuity and colour contrast, the pieces' sizes, the surface normals on both sides of
the border (a crease between a face and the surface under it is concave) and how high each
piece reaches above the table — trained on generated scenes, where the instance masks say
which pieces belong together. Pairs with a probability above ``threshold`` are joined
(connected components), so a threshold near 1 keeps one wrong edge from joining two objects.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy import ndimage
from torch import nn

N_FEATURES = 22
NEAR_PX = 4  # the border's neighbourhood on each side (normals, heights)


@dataclass
class MergeConfig:
    threshold: float = 0.98  # chosen on the val split (docs/notes/segmerge.md)
    hidden: int = 64

    def to_dict(self) -> dict:
        return asdict(self)


class MergeNet(nn.Module):
    """Pair features → the logit of "same object" (feature normalisation built in)."""

    def __init__(self, config: MergeConfig | None = None) -> None:
        super().__init__()
        self.config = config or MergeConfig()
        h = self.config.hidden
        self.register_buffer("mean", torch.zeros(N_FEATURES))
        self.register_buffer("std", torch.ones(N_FEATURES))
        self.net = nn.Sequential(nn.Linear(N_FEATURES, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(),
                                 nn.Linear(h, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net((features - self.mean) / self.std).squeeze(-1)

    @torch.no_grad()
    def probabilities(self, features: np.ndarray) -> np.ndarray:
        if not len(features):
            return np.zeros(0)
        return torch.sigmoid(self(torch.as_tensor(features, dtype=torch.float32))).numpy()


# -- features ----------------------------------------------------------------------------------
def _border_pixels(labels: np.ndarray, depth: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """(k, 4) rows (a, b, relative depth step, colour L1 step) for every pair of 4-neighbour
    pixels of two pieces (a < b)."""
    rows = []
    c = rgb.astype(np.float32)
    for sl_a, sl_b in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                       ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        a, b = labels[sl_a], labels[sl_b]
        m = (a != b) & (a != 0) & (b != 0)
        za, zb = depth[sl_a][m], depth[sl_b][m]
        rel = np.abs(za - zb) / np.maximum(np.minimum(za, zb), 1e-6)
        step = np.abs(c[sl_a][m] - c[sl_b][m]).sum(axis=-1)
        rows.append(np.stack([np.minimum(a[m], b[m]), np.maximum(a[m], b[m]), rel, step], 1))
    return np.concatenate(rows)


def _world_normals(depth: np.ndarray, K: np.ndarray, origin: tuple[int, int],
                   R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit normals (facing the camera) of a depth window, rotated to the world."""
    h, w = depth.shape
    # per column / row first, then broadcast: the same float64 operations per pixel as on
    # full index grids, without building them (this runs three times per image)
    x = ((np.arange(w) + origin[0]) - K[0, 2]) / K[0, 0]
    y = ((np.arange(h) + origin[1]) - K[1, 2]) / K[1, 1]
    P = np.stack([x[None, :] * depth, y[:, None] * depth, depth], -1).astype(np.float32)
    smooth = cv2.GaussianBlur(P, (5, 5), 0)
    n = np.cross(np.gradient(smooth, axis=1), np.gradient(smooth, axis=0))
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    n[(n * P).sum(-1) > 0] *= -1.0  # face the camera
    R = R.astype(np.float32)
    return P @ R.T, n @ R.T


def pair_features(labels: np.ndarray, depth: np.ndarray, rgb: np.ndarray, height: np.ndarray,
                  K: np.ndarray, R_world_camera: np.ndarray, origin: tuple[int, int] = (0, 0),
                  min_border_px: int = 5, depth_step: float = 0.03
                  ) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Touching piece pairs (a, b) of ``labels`` with at least ``min_border_px`` border pixels,
    and their (n, 22) features. ``depth``/``rgb``/``height`` are the same window as
    ``labels``; ``origin`` is the window's top-left pixel in the image."""
    ids = np.unique(labels)
    ids = ids[ids != 0]
    if len(ids) < 2:
        return [], np.zeros((0, N_FEATURES), np.float32)
    border = _border_pixels(labels, depth, rgb)
    if not len(border):
        return [], np.zeros((0, N_FEATURES), np.float32)
    flat, top = labels.ravel(), int(ids.max()) + 1
    # one integer per pair (a < b < top): sorts as the (a, b) rows would, much faster
    pair_key, inverse = np.unique(border[:, 0].astype(np.int64) * top
                                  + border[:, 1].astype(np.int64), return_inverse=True)
    keys = np.stack([pair_key // top, pair_key % top], 1)
    inverse = inverse.ravel()
    count = np.bincount(inverse)
    continuous = np.bincount(inverse, weights=border[:, 2] <= depth_step)
    depth_jump = np.bincount(inverse, weights=np.minimum(border[:, 2], 0.2))
    contrast = np.bincount(inverse, weights=border[:, 3])

    area = np.bincount(flat, minlength=top).astype(np.float64)
    colour = rgb.astype(np.float64) + 1.0
    chroma = colour / colour.sum(axis=-1, keepdims=True)

    def per_piece(values: np.ndarray) -> np.ndarray:
        return np.bincount(flat, weights=values.ravel(), minlength=top) / np.maximum(area, 1)

    mean_chroma = np.stack([per_piece(chroma[..., k]) for k in range(3)], 1)
    mean_rgb = np.stack([per_piece(colour[..., k]) for k in range(3)], 1)
    mean_h = per_piece(height)
    h_max, h_min = _piece_extremes(flat, height.ravel(), area)
    saturation = np.abs(mean_chroma - 1.0 / 3.0).sum(axis=1)
    P, N = _world_normals(depth, np.asarray(K, dtype=np.float64), origin,
                          np.asarray(R_world_camera, dtype=np.float64))
    boxes = ndimage.find_objects(labels)
    kernel = np.ones((2 * NEAR_PX + 1, 2 * NEAR_PX + 1), np.uint8)
    pairs, rows = [], []
    for (a, b), n, k, jump, step in zip(keys, count, continuous, depth_jump, contrast):
        if n < min_border_px:
            continue
        win = _union_window(boxes[a - 1], boxes[b - 1], NEAR_PX, labels.shape)
        la = labels[win] == a
        lb = labels[win] == b
        near_a = la & cv2.dilate(lb.astype(np.uint8), kernel).astype(bool)
        near_b = lb & cv2.dilate(la.astype(np.uint8), kernel).astype(bool)
        pw, nw, hw = P[win], N[win], height[win]
        na, nb = _unit(nw[near_a].mean(0)), _unit(nw[near_b].mean(0))
        ha, hb = float(hw[near_a].mean()), float(hw[near_b].mean())
        towards = _unit(pw[near_a].mean(0) - pw[near_b].mean(0))
        hi, lo = (a, b) if mean_h[a] >= mean_h[b] else (b, a)  # the higher piece first
        if hi != a:
            na, nb, ha, hb, towards = nb, na, hb, ha, -towards
        rows.append([
            np.abs(mean_chroma[hi] - mean_chroma[lo]).sum() * 10,
            np.abs(mean_rgb[hi] - mean_rgb[lo]).sum() / 255,
            (mean_rgb[hi].sum() - mean_rgb[lo].sum()) / 765,
            k / n, np.log(n), np.log(area[hi]), np.log(area[lo]),
            np.log(n / np.sqrt(min(area[hi], area[lo]))),
            step / n / 255, jump / n * 10,
            float((na - nb) @ towards),  # > 0 convex (one object's edge), < 0 a concave crease
            float(na @ nb), float(na[2]), float(nb[2]),
            (mean_h[hi] - mean_h[lo]) * 20, (h_min[hi] - hb) * 20, (h_max[hi] - h_max[lo]) * 20,
            (ha - hb) * 20, (h_min[hi] - h_min[lo]) * 20,
            min(saturation[hi], saturation[lo]) * 5, max(saturation[hi], saturation[lo]) * 5,
            1.0,
        ])
        pairs.append((int(a), int(b)))
    return pairs, np.asarray(rows, dtype=np.float32).reshape(-1, N_FEATURES)


def _piece_extremes(flat_labels: np.ndarray, values: np.ndarray, area: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Each label's largest and smallest value (0 for a label with no pixel; ``area``: the
    labels' pixel counts), as ``ndimage.maximum`` / ``minimum`` give, without their sort."""
    present = area > 0
    high = np.full(len(area), -np.inf, values.dtype)
    low = np.full(len(area), np.inf, values.dtype)
    np.maximum.at(high, flat_labels, values)
    np.minimum.at(low, flat_labels, values)
    high[~present] = 0
    low[~present] = 0
    return high, low


def _union_window(box_a, box_b, pad: int, shape) -> tuple[slice, slice]:
    return tuple(slice(max(0, min(p.start, q.start) - pad), min(s, max(p.stop, q.stop) + pad))
                 for p, q, s in zip(box_a, box_b, shape))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / (np.linalg.norm(v) + 1e-9)


def same_object_targets(labels: np.ndarray, instances: np.ndarray,
                        pairs: Sequence[tuple[int, int]]) -> np.ndarray:
    """1 where both pieces lie mostly on the same labelled instance, else 0."""
    both = np.zeros((int(labels.max()) + 1, int(instances.max()) + 1), np.int64)
    np.add.at(both, (labels.ravel(), instances.ravel().astype(np.int64)), 1)
    owner = both.argmax(axis=1)
    return np.array([float(owner[a] == owner[b] and owner[a] != 0) for a, b in pairs],
                    np.float32)


# -- checkpoints -------------------------------------------------------------------------------
def save_merge_net(net: MergeNet, path: Path, meta: dict) -> None:
    torch.save({"kind": "segment_merge", "config": net.config.to_dict(),
                "state_dict": net.state_dict(), "meta": meta}, path)


def load_merge_net(path: Path) -> MergeNet:
    from .checkpoint import CheckpointError

    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or ckpt.get("kind") != "segment_merge":
        raise CheckpointError(f"{path}: not a segment-merge checkpoint (expected kind "
                              f"'segment_merge', got {ckpt.get('kind') if isinstance(ckpt, dict) else type(ckpt).__name__!r})")
    net = MergeNet(MergeConfig(**ckpt["config"]))
    net.load_state_dict(ckpt["state_dict"])
    net.meta = ckpt.get("meta", {})
    return net.eval()
