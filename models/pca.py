"""Grasp orientation from the completed shape (seed 004 §2.4.3, reference/shape-completion.md).

The principal axis v of the completed voxel centres in the world frame (z up, table at z = 0),
sign fixed so v_z ≥ 0, has elevation φ = arcsin(v_z). An upright elongated object (φ ≈ 90°)
wants a lateral grasp, a lying one (φ ≈ 0°) a top grasp: wrist angle = 90° − φ, from lateral
(0°) to top (90°). When the two largest eigenvalues are nearly equal (a sphere, a cube, a disc)
the axis is ill-defined, and that is reported instead of an arbitrary angle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ILL_DEFINED_RATIO = 0.8  # λ2 / λ1 above this: no principal axis to align the wrist with
MIN_GRASP_HEIGHT_M = 0.065  # seed 004: grasps under 6.5 cm above the table were not executed


@dataclass(frozen=True)
class PrincipalAxes:
    center: np.ndarray  # (3,) world, mean of the points
    axes: np.ndarray  # (3, 3) columns = principal axes, by decreasing eigenvalue; axes[:, 0]·z ≥ 0
    eigenvalues: np.ndarray  # (3,) m², decreasing
    ill_defined: bool  # λ2 / λ1 > ILL_DEFINED_RATIO
    elevation_deg: float | None  # of the principal axis above the table plane
    wrist_angle_deg: float | None  # 0 = lateral, 90 = top; None when ill-defined

    @property
    def axis_ratio(self) -> float:
        return float(self.eigenvalues[1] / self.eigenvalues[0]) if self.eigenvalues[0] > 0 else 1.0

    def to_dict(self) -> dict:
        return {"center": np.round(self.center, 5).tolist(),
                "axes": np.round(self.axes.T, 5).tolist(),  # one row per axis
                "eigenvalues": [float(f"{v:.4g}") for v in self.eigenvalues],
                "axis_ratio": round(self.axis_ratio, 4), "ill_defined": self.ill_defined,
                "elevation_deg": None if self.elevation_deg is None else round(self.elevation_deg, 2),
                "wrist_angle_deg": None if self.wrist_angle_deg is None
                else round(self.wrist_angle_deg, 2)}


def principal_axes(points: np.ndarray, ill_defined_ratio: float = ILL_DEFINED_RATIO
                   ) -> PrincipalAxes:
    """PCA of (N, 3) world points (N ≥ 2; raises ValueError otherwise)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        raise ValueError(f"PCA needs at least 2 points, got {len(pts)}")
    center = pts.mean(axis=0)
    values, vectors = np.linalg.eigh(np.cov(pts - center, rowvar=False))
    order = np.argsort(values)[::-1]
    values, vectors = np.clip(values[order], 0.0, None), vectors[:, order]
    if vectors[2, 0] < 0:
        vectors[:, 0] = -vectors[:, 0]
    vectors[:, 2] = np.cross(vectors[:, 0], vectors[:, 1])  # right-handed
    ratio = values[1] / values[0] if values[0] > 0 else 1.0
    ill = bool(ratio > ill_defined_ratio)
    elevation = float(np.degrees(np.arcsin(np.clip(vectors[2, 0], 0.0, 1.0))))
    return PrincipalAxes(center, vectors, values, ill, None if ill else elevation,
                         None if ill else 90.0 - elevation)


def height_warning(grasp_point: np.ndarray | None,
                   min_height_m: float = MIN_GRASP_HEIGHT_M) -> str | None:
    """Seed 004's rule: a grasp point under 6.5 cm above the table would bring the hand into
    the table. Returns the warning text, or None when the point is high enough."""
    if grasp_point is None:
        return None
    z = float(grasp_point[2])
    if z < min_height_m:
        return (f"grasp point {z * 100:.1f} cm above the table, under the "
                f"{min_height_m * 100:.1f} cm limit: the hand would hit the table")
    return None
