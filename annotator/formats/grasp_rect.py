"""Grasp rectangles: VMRD's four corners ↔ StackLens's (cx, cy, w, h, θ).

From shared/reference/datasets.md: the centre is the midpoint of p1 and p3, ``w = |p1 p2|``
(the gripper's opening direction), ``h = |p2 p3|``, ``θ = atan((y2 − y1) / (x2 − x1))`` in
degrees. atan folds θ into (−90°, 90°]: a rectangle turned by 180° is the same grasp.
"""
from __future__ import annotations

import math

import numpy as np

from ..labels import Grasp

DECIMALS = 6
"""Converted values are rounded to a micro-pixel / micro-degree, so that a grasp written to
VMRD corners and read back is the same number, not one off in the 15th digit."""


def fold_angle(theta_deg: float) -> float:
    """``theta_deg`` moved into (−90°, 90°] by multiples of 180°."""
    t = math.fmod(theta_deg, 180.0)
    if t > 90.0:
        t -= 180.0
    elif t <= -90.0:
        t += 180.0
    return t


def corners_to_grasp(corners: np.ndarray) -> Grasp:
    """A grasp from its four corners (4, 2) in VMRD order p1, p2, p3, p4."""
    p = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    centre = (p[0] + p[2]) / 2
    w = float(np.linalg.norm(p[1] - p[0]))
    h = float(np.linalg.norm(p[2] - p[1]))
    dx, dy = p[1] - p[0]
    theta = fold_angle(math.degrees(math.atan2(dy, dx)))  # atan(dy/dx), also for dx = 0
    r = lambda v: round(float(v), DECIMALS) + 0.0  # noqa: E731  (+0.0 turns -0.0 into 0.0)
    return Grasp(r(centre[0]), r(centre[1]), r(w), r(h), r(fold_angle(theta)))


def grasp_to_corners(grasp: Grasp) -> np.ndarray:
    """The four corners (4, 2) p1, p2, p3, p4: p1 → p2 runs along ``w`` at angle θ, p2 → p3
    along ``h``, so that ``corners_to_grasp`` gives the grasp back."""
    t = math.radians(grasp.theta_deg)
    u = np.array([math.cos(t), math.sin(t)]) * grasp.w  # opening direction
    v = np.array([-math.sin(t), math.cos(t)]) * grasp.h  # jaw direction
    p1 = np.array([grasp.cx, grasp.cy]) - u / 2 - v / 2
    return np.stack([p1, p1 + u, p1 + u + v, p1 + v])
