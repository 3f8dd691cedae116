"""Back-projection of depth images and per-object 3D geometry (plain functions on arrays)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .scene import Camera


def pixel_rays(camera: Camera, stride: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel-centre grids (u, v) of the image sampled every ``stride`` pixels, and their
    normalised camera rays (…, 3) with z = 1."""
    K = camera.K
    v, u = np.mgrid[0:camera.height:stride, 0:camera.width:stride].astype(np.float32)
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    rays = np.stack([x, y, np.ones_like(x)], axis=-1)
    return u, v, rays


def depth_to_points_camera(depth_m: np.ndarray, camera: Camera, stride: int = 1
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the camera frame for pixels with a depth reading, and their flat pixel
    indices (N,) into the full-resolution image. ``depth_m`` is planar z-depth in metres."""
    _, _, rays = pixel_rays(camera, stride)
    z = depth_m[::stride, ::stride]
    valid = z > 0
    pts = rays[valid] * z[valid][:, None]
    rows, cols = np.nonzero(valid)
    flat = (rows * stride) * camera.width + cols * stride
    return pts.astype(np.float32), flat


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 rigid transform to (N, 3) points."""
    T = np.asarray(T, dtype=np.float64)
    return (points @ T[:3, :3].T.astype(points.dtype)) + T[:3, 3].astype(points.dtype)


def depth_to_points_world(depth_m: np.ndarray, camera: Camera, stride: int = 1
                          ) -> tuple[np.ndarray, np.ndarray]:
    pts, flat = depth_to_points_camera(depth_m, camera, stride)
    return transform_points(camera.T_world_camera, pts), flat


def object_points(points: np.ndarray, flat_index: np.ndarray, instances: np.ndarray
                  ) -> dict[int, np.ndarray]:
    """Split back-projected points by instance id (0 = background is dropped)."""
    ids = instances.reshape(-1)[flat_index]
    order = np.argsort(ids, kind="stable")
    ids_sorted = ids[order]
    values, starts = np.unique(ids_sorted, return_index=True)
    out: dict[int, np.ndarray] = {}
    for k, value in enumerate(values):
        if value == 0:
            continue
        end = starts[k + 1] if k + 1 < len(starts) else len(ids_sorted)
        out[int(value)] = points[order[starts[k]:end]]
    return out


@dataclass(frozen=True)
class Box3D:
    """An oriented box: ``rotation`` columns are the box axes in the world frame."""

    center: np.ndarray
    extents: np.ndarray
    rotation: np.ndarray

    def corners(self) -> np.ndarray:
        """(8, 3) corners in the world frame."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=np.float64)
        return self.center + (signs * (self.extents / 2)) @ self.rotation.T


def gravity_aligned_box(points: np.ndarray, trim: float = 0.01) -> Box3D | None:
    """Box with a vertical z axis and the tightest yaw around the object's points (world
    frame, z up) — the natural box for objects resting on a table. ``trim`` drops that
    fraction of outliers (depth edges) on each side. None for fewer than 4 points."""
    if len(points) < 4:
        return None
    pts = np.asarray(points, dtype=np.float64)
    if trim > 0 and len(pts) > 50:
        lo, hi = np.quantile(pts, [trim, 1 - trim], axis=0)
        keep = np.all((pts >= lo) & (pts <= hi), axis=1)
        if keep.sum() >= 4:
            pts = pts[keep]
    (cx, cy), (w, h), angle = cv2.minAreaRect(pts[:, :2].astype(np.float32))
    a = np.deg2rad(angle)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    z0, z1 = pts[:, 2].min(), pts[:, 2].max()
    return Box3D(np.array([cx, cy, (z0 + z1) / 2]),
                 np.array([max(w, 1e-4), max(h, 1e-4), max(z1 - z0, 1e-4)]), R)


def centroid(points: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=np.float64).mean(axis=0)


def bbox_from_mask(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """0-based [x1, y1, x2, y2] (x2, y2 exclusive) of a boolean mask, None when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1
