"""Viewpoints: exact pinhole intrinsics and poses for PyBullet's renderer, and their sampling.

The pose ``T_world_camera`` is the single source of truth; the OpenGL view matrix is derived
from it. Camera frame as OpenCV (x right, y down, z forward); OpenGL's camera looks down −z with
y up, hence the diag(1, −1, −1) flip between the two.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from annotator import Camera

WIDTH, HEIGHT = 640, 480
NEAR, FAR = 0.05, 4.0
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class View:
    """A camera for :func:`sim.render.render`: image size, vertical field of view, clip planes
    and the pose (4×4, camera → world)."""

    T_world_camera: np.ndarray
    fov_deg: float = 50.0
    width: int = WIDTH
    height: int = HEIGHT
    near: float = NEAR
    far: float = FAR

    @property
    def K(self) -> np.ndarray:
        f = self.height / (2.0 * math.tan(math.radians(self.fov_deg) / 2.0))
        # TinyRenderer samples column u at x = u and writes its rows bottom-up, so the row of
        # the optical axis is H/2 − 1, not H/2 (checked by deprojecting a rendered plane).
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0 - 1.0],
                         [0.0, 0.0, 1.0]])

    def camera(self) -> Camera:
        return Camera(self.width, self.height, self.K, np.array(self.T_world_camera, dtype=float))

    def view_matrix(self) -> list[float]:
        """OpenGL world → camera matrix, column-major as PyBullet expects."""
        V = _CV_TO_GL @ np.linalg.inv(self.T_world_camera)
        return V.T.reshape(-1).tolist()

    def projection_matrix(self) -> list[float]:
        return list(p.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height,
                                                 self.near, self.far))

    def metric_depth(self, buffer: np.ndarray) -> np.ndarray:
        """Planar z-depth in metres from PyBullet's non-linear depth buffer."""
        d = buffer.astype(np.float64)
        return self.far * self.near / (self.far - (self.far - self.near) * d)


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
            ) -> np.ndarray:
    """Pose (camera → world) of an OpenCV camera at ``eye`` looking at ``target`` with image
    rows aligned to ``up`` (must not be parallel to the viewing direction)."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


@dataclass(frozen=True)
class ViewRanges:
    """Ranges of the random viewpoint: elevation above the table plane and distance to the
    target (degrees, metres)."""

    elevation_deg: tuple[float, float] = (40.0, 80.0)
    distance_m: tuple[float, float] = (0.6, 1.0)
    fov_deg: tuple[float, float] = (45.0, 55.0)
    target_jitter_m: float = 0.03


def orbit_pose(target: np.ndarray, azimuth: float, elevation: float, distance: float) -> np.ndarray:
    """Camera pose on a sphere around ``target`` (angles in radians)."""
    offset = distance * np.array([math.cos(elevation) * math.cos(azimuth),
                                  math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
    return look_at(np.asarray(target, dtype=float) + offset, target)


def project(view: View, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) and depths (N,) of world points (N, 3)."""
    T_camera_world = np.linalg.inv(view.T_world_camera)
    pc = points @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
    z = pc[:, 2]
    uv = (pc[:, :2] / np.maximum(z, 1e-9)[:, None]) * np.diag(view.K)[:2] + view.K[:2, 2]
    return uv, z


def in_frame(view: View, points: np.ndarray, margin: float = 0.04) -> bool:
    """Whether all points are in front of the camera and inside the image, ``margin`` (a share
    of the image size) away from its border."""
    uv, z = project(view, points)
    size = np.array([view.width, view.height])
    return bool(np.all(z > view.near) and np.all(uv >= margin * size)
                and np.all(uv <= (1 - margin) * size))


def sample_view(rng: np.random.Generator, target: np.ndarray, ranges: ViewRanges = ViewRanges(),
                keep_in_view: np.ndarray | None = None, max_distance_m: float = 1.25) -> View:
    """A random oblique view of ``target`` (e.g. the centre of the objects). With
    ``keep_in_view`` (N, 3), the camera backs off along its viewing ray, up to
    ``max_distance_m``, until those points are all in the image."""
    jitter = rng.uniform(-ranges.target_jitter_m, ranges.target_jitter_m, size=3) * [1, 1, 0.3]
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    elevation = math.radians(rng.uniform(*ranges.elevation_deg))
    distance = rng.uniform(*ranges.distance_m)
    fov = round(float(rng.uniform(*ranges.fov_deg)), 3)
    aim = np.asarray(target) + jitter
    view = View(orbit_pose(aim, azimuth, elevation, distance), fov)
    while (keep_in_view is not None and not in_frame(view, keep_in_view)
           and distance < max_distance_m):
        distance = min(distance + 0.05, max_distance_m)
        view = View(orbit_pose(aim, azimuth, elevation, distance), fov)
    return view
