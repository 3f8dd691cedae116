"""The world frame of a capture from its table plane: z up, the table at z = 0."""
from __future__ import annotations

import numpy as np


def pose_from_plane(plane: np.ndarray, inliers: np.ndarray) -> np.ndarray:
    """``T_world_camera`` for a table plane ``a x + b y + c z + d = 0`` in camera coordinates
    and its inlier points (N, 3, camera frame).

    The world z axis is the plane normal pointing to the camera's side (so z is up and the
    camera is above the table), the origin is the middle of the table points dropped onto the
    plane, and the world x axis is the camera's x axis laid flat on the table (so "right" in
    the image stays roughly +x)."""
    a, b, c, d = (float(v) for v in plane)
    n = np.array([a, b, c])
    scale = np.linalg.norm(n)
    n, d = n / scale, d / scale
    if d < 0:  # the camera (the origin) must lie on the positive side
        n, d = -n, -d
    centre = np.asarray(inliers, dtype=np.float64).reshape(-1, 3).mean(axis=0)
    origin = centre - (n @ centre + d) * n
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:  # camera x along the normal: use its z axis instead
        x = np.array([0.0, 0.0, 1.0]) - n[2] * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    R_camera_world = np.stack([x, y, n], axis=1)  # columns: world axes in camera coordinates
    T = np.eye(4)
    T[:3, :3] = R_camera_world.T
    T[:3, 3] = -R_camera_world.T @ origin
    return T


def fit_plane(points: np.ndarray) -> np.ndarray:
    """Least-squares plane (a, b, c, d) through points known to lie on it (N ≥ 3)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    n = vt[-1]
    return np.array([*n, -float(n @ centre)])
