"""PCA wrist angle on known shapes (seed 004 §2.4.3)."""
from __future__ import annotations

import numpy as np
import pytest

from models.pca import height_warning, principal_axes


def solid(inside, lo, hi, step=0.004):
    axes = [np.arange(a, b, step) for a, b in zip(lo, hi)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return pts[inside(pts)]


def test_upright_cylinder_wants_a_lateral_grasp():
    pts = solid(lambda p: p[:, 0] ** 2 + p[:, 1] ** 2 <= 0.03 ** 2, (-0.03, -0.03, 0), (0.03, 0.03, 0.15))
    pca = principal_axes(pts)
    assert not pca.ill_defined
    assert pca.elevation_deg == pytest.approx(90.0, abs=1.0)
    assert pca.wrist_angle_deg == pytest.approx(0.0, abs=1.0)
    assert pca.axes[2, 0] > 0.99


def test_lying_box_wants_a_top_grasp():
    pts = solid(lambda p: np.ones(len(p), bool), (-0.1, -0.03, 0), (0.1, 0.03, 0.04))
    pca = principal_axes(pts)
    assert pca.wrist_angle_deg == pytest.approx(90.0, abs=1.0)
    assert abs(pca.axes[0, 0]) > 0.99  # along the box's long x side
    assert pca.axes[2, 0] >= 0  # sign convention: v_z ≥ 0


def test_tilted_rod_angle_is_continuous():
    t = np.linspace(-0.1, 0.1, 400)
    a = np.radians(30)
    pts = np.stack([t * np.cos(a), np.zeros_like(t), t * np.sin(a)], axis=1)
    pts += np.random.default_rng(0).normal(scale=0.002, size=pts.shape)
    pca = principal_axes(pts)
    assert pca.elevation_deg == pytest.approx(30.0, abs=1.5)
    assert pca.wrist_angle_deg == pytest.approx(60.0, abs=1.5)


def test_sphere_axis_is_ill_defined():
    pts = solid(lambda p: (p ** 2).sum(axis=1) <= 0.04 ** 2, (-0.04,) * 3, (0.04,) * 3)
    pca = principal_axes(pts)
    assert pca.ill_defined and pca.wrist_angle_deg is None and pca.elevation_deg is None
    assert pca.to_dict()["ill_defined"] is True


def test_too_few_points():
    with pytest.raises(ValueError, match="at least 2"):
        principal_axes(np.zeros((1, 3)))


def test_height_warning_below_six_and_a_half_cm():
    assert "4.0 cm" in height_warning(np.array([0.0, 0.0, 0.04]))
    assert height_warning(np.array([0.0, 0.0, 0.08])) is None
    assert height_warning(None) is None
