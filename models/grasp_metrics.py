"""The grasp rectangle metric (Cornell / Jacquard convention, reference/metrics.md).

A predicted rectangle matches a ground-truth one when the angles differ by less than 30°
(modulo 180°: a two-finger grasp is symmetric) and the IoU of the two rotated rectangles is
above 0.25. Rectangles are :class:`annotator.Grasp`: centre, opening ``w`` along the direction
(cos θ, sin θ) in pixel coordinates (x right, y down), jaw size ``h``.
"""
from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from annotator import Grasp

IOU_THRESHOLD = 0.25
ANGLE_THRESHOLD_DEG = 30.0


def grasp_corners(g: Grasp) -> np.ndarray:
    """(4, 2) corners in pixels, in order around the rectangle."""
    t = np.deg2rad(g.theta_deg)
    u = np.array([np.cos(t), np.sin(t)]) * g.w / 2  # half the opening, along the fingers' travel
    v = np.array([-np.sin(t), np.cos(t)]) * g.h / 2  # half the jaw size
    c = np.array([g.cx, g.cy])
    return np.stack([c - u - v, c + u - v, c + u + v, c - u + v])


def angle_difference_deg(a_deg: float, b_deg: float) -> float:
    """|a − b| modulo 180°, in [0, 90]."""
    d = abs(a_deg - b_deg) % 180.0
    return min(d, 180.0 - d)


def rectangle_iou(a: Grasp, b: Grasp) -> float:
    """IoU of two rotated rectangles (OpenCV's exact convex intersection); 0 for degenerate ones."""
    area_a, area_b = a.w * a.h, b.w * b.h
    if not (area_a > 0 and area_b > 0) or not np.isfinite([a.cx, a.cy, b.cx, b.cy]).all():
        return 0.0
    ra = ((float(a.cx), float(a.cy)), (float(a.w), float(a.h)), float(a.theta_deg))
    rb = ((float(b.cx), float(b.cy)), (float(b.w), float(b.h)), float(b.theta_deg))
    kind, points = cv2.rotatedRectangleIntersection(ra, rb)
    if kind == cv2.INTERSECT_NONE or points is None or len(points) < 3:
        return 0.0
    inter = float(cv2.contourArea(cv2.convexHull(points)))
    return inter / (area_a + area_b - inter)


def grasp_matches(pred: Grasp, gt: Grasp, iou_threshold: float = IOU_THRESHOLD,
                  angle_threshold_deg: float = ANGLE_THRESHOLD_DEG) -> bool:
    return (angle_difference_deg(pred.theta_deg, gt.theta_deg) < angle_threshold_deg
            and rectangle_iou(pred, gt) > iou_threshold)


def matches_any(pred: Grasp | None, gts: Sequence[Grasp], **thresholds) -> bool:
    """Top-1 correctness: ``pred`` matches at least one of ``gts`` (no prediction: wrong)."""
    return pred is not None and any(grasp_matches(pred, g, **thresholds) for g in gts)
