"""Pixel-wise grasp maps (GG-CNN / GR-ConvNet): training targets from rectangles, and
rectangles from predicted maps — both exactly as reference/grasp-nets.md describes.

Maps are (4, H, W) float32 in channel order quality, cos 2θ, sin 2θ, width / max_width. The 2θ
encoding makes θ and θ + 180° the same grasp.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter, maximum_filter

from annotator import Grasp

from .grasp_metrics import grasp_corners

MAX_WIDTH_PX = 150.0  # GG-CNN's width normalisation: clip(0, 150) / 150


@dataclass(frozen=True)
class PostprocessConfig:
    """Reference post-processing: blur, then ``peak_local_max`` on the quality map.

    ``blur_angle_vectors``: blur cos 2θ and sin 2θ and take the angle after (default), not the
    angle itself as the references do — θ wraps at ±90°, so blurring θ turns a peak whose
    neighbours read +89° and −89° into 0°. Chosen on the val split (twelfth session)."""

    blur_angle_vectors: bool = True
    quality_sigma: float = 2.0
    angle_sigma: float = 2.0
    width_sigma: float = 1.0
    min_distance: int = 20
    threshold_abs: float = 0.2
    num_peaks: int = 10


@dataclass
class GraspMaps:
    """Post-processed maps: quality, angle θ (radians), opening width (pixels)."""

    quality: np.ndarray
    angle: np.ndarray
    width: np.ndarray


def grasp_targets(grasps: list[Grasp], size: tuple[int, int],
                  max_width: float = MAX_WIDTH_PX) -> np.ndarray:
    """(4, H, W) targets: for each rectangle, the rectangle with the same centre and angle, one
    third of its length along the gripper axis and the full jaw size, is filled with q = 1,
    the rectangle's angle and its opening width (later rectangles overwrite earlier ones)."""
    h, w = size
    q = np.zeros((h, w), np.float32)
    ang = np.zeros((h, w), np.float32)
    width = np.zeros((h, w), np.float32)
    for g in grasps:
        inner = Grasp(g.cx, g.cy, g.w / 3.0, g.h, g.theta_deg)
        mask = np.zeros((h, w), np.uint8)
        # fillPoly takes integer vertices: 8 fractional bits keep sub-pixel corners
        cv2.fillPoly(mask, [np.round(grasp_corners(inner) * 256).astype(np.int32)], 1,
                     lineType=cv2.LINE_8, shift=8)
        if not mask.any():  # thinner than a pixel: keep at least the centre
            x, y = int(round(g.cx)), int(round(g.cy))
            if 0 <= x < w and 0 <= y < h:
                mask[y, x] = 1
        inside = mask.astype(bool)
        q[inside] = 1.0
        ang[inside] = np.deg2rad(g.theta_deg)
        width[inside] = g.w
    # outside every rectangle the angle is 0 (cos 2θ = 1, sin 2θ = 0), as in the references
    return np.stack([q, np.cos(2 * ang), np.sin(2 * ang),
                     np.clip(width, 0, max_width) / max_width]).astype(np.float32)


def postprocess(output: np.ndarray, config: PostprocessConfig = PostprocessConfig(),
                max_width: float = MAX_WIDTH_PX) -> GraspMaps:
    """Network output (4, H, W) → blurred quality, angle and width maps."""
    q, cos2, sin2, w = np.asarray(output, dtype=np.float64)
    if config.blur_angle_vectors:
        blur = lambda a: gaussian_filter(a, config.angle_sigma, mode="nearest")  # noqa: E731
        angle = np.arctan2(blur(sin2), blur(cos2)) / 2.0
    else:
        angle = gaussian_filter(np.arctan2(sin2, cos2) / 2.0, config.angle_sigma, mode="nearest")
    return GraspMaps(quality=gaussian_filter(q, config.quality_sigma, mode="nearest"),
                     angle=angle,
                     width=gaussian_filter(w * max_width, config.width_sigma, mode="nearest"))


def peak_local_max(image: np.ndarray, min_distance: int, threshold_abs: float,
                   num_peaks: int) -> np.ndarray:
    """(k, 2) [row, col] of the highest local maxima above ``threshold_abs``, at least
    ``min_distance`` apart (Chebyshev), best first — skimage's ``peak_local_max`` without its
    border exclusion, so that an object at the border of the view still gets a grasp."""
    image = np.nan_to_num(np.asarray(image, dtype=np.float64), nan=-np.inf)
    size = 2 * max(int(min_distance), 0) + 1
    candidates = (image == maximum_filter(image, size=size, mode="nearest")) & (image > threshold_abs)
    rows, cols = np.nonzero(candidates)
    order = np.argsort(-image[rows, cols], kind="stable")
    kept: list[tuple[int, int]] = []
    for r, c in zip(rows[order], cols[order]):
        # plateaus give several equal maxima: keep the first, drop its neighbours
        if all(max(abs(r - kr), abs(c - kc)) >= max(min_distance, 1) for kr, kc in kept):
            kept.append((int(r), int(c)))
            if len(kept) >= num_peaks:
                break
    return np.array(kept, dtype=np.int64).reshape(-1, 2)


def grasp_at(maps: GraspMaps, row: int, col: int) -> Grasp:
    """The rectangle of pixel (row, col): opening = width map, jaw size = opening / 2."""
    width = max(float(maps.width[row, col]), 0.0)
    return Grasp(float(col), float(row), width, width / 2.0,
                 float(np.rad2deg(maps.angle[row, col])))


def detect_grasps(maps: GraspMaps, config: PostprocessConfig = PostprocessConfig()
                  ) -> list[tuple[Grasp, float]]:
    """Rectangles at the quality peaks, with their quality, best first."""
    peaks = peak_local_max(maps.quality, config.min_distance, config.threshold_abs, config.num_peaks)
    return [(grasp_at(maps, r, c), float(maps.quality[r, c])) for r, c in peaks]
