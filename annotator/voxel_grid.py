"""The object-centred 40³ voxel grid of single-view shape completion (Varley et al. 2017).

A partial view (an object's depth points) defines the grid: its z axis runs along the camera's
viewing ray through the points, the voxel size is the cloud's largest extent / (0.8 · 40) so the
cloud fills 80 % of the grid, and the cloud's bounding-box centre sits at (0.5, 0.5, 0.45) · 40,
leaving room behind it for the unseen back. Shared by models/ (network input, PCA) and sim/
(ground truth voxelised from the mesh in the same grid), which may not import each other.

Grid coordinates are continuous voxel units: voxel (i, j, k) spans [i, i + 1) × … and its centre
is (i + 0.5, j + 0.5, k + 0.5); occupancy arrays are indexed [i, j, k] = [x, y, z].
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

GRID_SIZE = 40
FILL = 0.8  # share of the grid the partial cloud's largest extent spans
ANCHOR = (0.5, 0.5, 0.45)  # bounding-box centre of the cloud, as a share of the grid size
MIN_POINTS = 10  # fewer points than this do not define a shape
MIN_EXTENT_M = 0.002  # a cloud smaller than this (a one-pixel mask) defines no grid


class VoxelGridError(ValueError):
    """The points cannot define a grid (too few, degenerate or not finite)."""


@dataclass(frozen=True)
class VoxelGrid:
    """A cubic grid of ``size``³ voxels of edge ``pitch`` metres. ``rotation`` columns are the
    grid's x, y, z axes in the world frame; the world point ``center`` maps to the grid
    coordinate ``ANCHOR · size``."""

    rotation: np.ndarray  # (3, 3)
    center: np.ndarray  # (3,) world
    pitch: float
    size: int = GRID_SIZE

    @property
    def anchor(self) -> np.ndarray:
        return np.asarray(ANCHOR, dtype=np.float64) * self.size

    def world_to_grid(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points → continuous grid coordinates (voxel units)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return (p - self.center) @ self.rotation / self.pitch + self.anchor

    def grid_to_world(self, coords: np.ndarray) -> np.ndarray:
        """(N, 3) continuous grid coordinates → world points (the inverse of world_to_grid)."""
        g = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
        return self.center + ((g - self.anchor) * self.pitch) @ self.rotation.T

    def voxel_centers(self, occupancy: np.ndarray) -> np.ndarray:
        """World centres (N, 3) of the occupied voxels of a (size,)³ boolean array."""
        return self.grid_to_world(np.argwhere(occupancy) + 0.5)

    def occupancy(self, points: np.ndarray) -> np.ndarray:
        """(size,)³ bool: a voxel is occupied when at least one point falls in it (points
        outside the grid are dropped)."""
        idx = np.floor(self.world_to_grid(points)).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.size), axis=1)
        grid = np.zeros((self.size,) * 3, dtype=bool)
        i = idx[inside]
        grid[i[:, 0], i[:, 1], i[:, 2]] = True
        return grid

    @property
    def world_from_grid(self) -> np.ndarray:
        """4×4 transform from grid coordinates (voxel units) to world coordinates."""
        T = np.eye(4)
        T[:3, :3] = self.rotation * self.pitch
        T[:3, 3] = self.center - self.rotation @ (self.anchor * self.pitch)
        return T

    def to_dict(self) -> dict[str, Any]:
        return {"rotation": np.round(self.rotation, 8).tolist(),
                "center": np.round(self.center, 8).tolist(),
                "pitch": round(float(self.pitch), 9), "size": int(self.size)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "VoxelGrid":
        return cls(np.asarray(d["rotation"], dtype=np.float64),
                   np.asarray(d["center"], dtype=np.float64), float(d["pitch"]),
                   int(d.get("size", GRID_SIZE)))


def viewing_rotation(view_dir: np.ndarray, camera_x: np.ndarray) -> np.ndarray:
    """Grid axes (columns) with z along ``view_dir`` and x as close as possible to the
    camera's x axis (so grid slices look like the image)."""
    z = np.asarray(view_dir, dtype=np.float64)
    z = z / np.linalg.norm(z)
    x = np.asarray(camera_x, dtype=np.float64) - np.dot(camera_x, z) * z
    if np.linalg.norm(x) < 1e-6:  # looking along the camera's x axis: any perpendicular will do
        x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def finite_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p[np.all(np.isfinite(p), axis=1)]


def partial_view_grid(points_world: np.ndarray, T_world_camera: np.ndarray,
                      size: int = GRID_SIZE) -> VoxelGrid:
    """The Varley grid of one object's observed points (world frame) seen from the camera at
    ``T_world_camera``. Raises VoxelGridError for fewer than MIN_POINTS finite points or a
    cloud smaller than MIN_EXTENT_M."""
    pts = finite_points(points_world)
    if len(pts) < MIN_POINTS:
        raise VoxelGridError(f"{len(pts)} finite depth point(s) on the object; at least "
                             f"{MIN_POINTS} are needed for a voxel grid")
    T = np.asarray(T_world_camera, dtype=np.float64)
    eye = T[:3, 3]
    rotation = viewing_rotation(pts.mean(axis=0) - eye, T[:3, 0])
    local = pts @ rotation
    lo, hi = local.min(axis=0), local.max(axis=0)
    extent = float((hi - lo).max())
    if extent < MIN_EXTENT_M:
        raise VoxelGridError(f"the object's depth points span {extent * 1000:.2f} mm; at least "
                             f"{MIN_EXTENT_M * 1000:.0f} mm are needed for a voxel grid")
    center = rotation @ ((lo + hi) / 2)
    return VoxelGrid(rotation, center, extent / (FILL * size), size)


def partial_view_voxels(points_world: np.ndarray, T_world_camera: np.ndarray,
                        size: int = GRID_SIZE) -> tuple[VoxelGrid, np.ndarray]:
    """(grid, binary occupancy) of one object's observed points."""
    grid = partial_view_grid(points_world, T_world_camera, size)
    return grid, grid.occupancy(finite_points(points_world))


def surface_voxels(occupancy: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty (or outside) 6-neighbour."""
    occ = np.asarray(occupancy, dtype=bool)
    padded = np.pad(occ, 1, constant_values=False)
    interior = occ.copy()
    for axis in range(3):
        for shift in (-1, 1):
            interior &= np.roll(padded, shift, axis=axis)[1:-1, 1:-1, 1:-1]
    return occ & ~interior


def seen_free_voxels(grid: VoxelGrid, depth_m: np.ndarray, K: np.ndarray,
                     T_world_camera: np.ndarray, observed: np.ndarray | None = None
                     ) -> np.ndarray:
    """(size,)³ bool: the voxels the camera saw through. A voxel is seen free when its centre
    projects into the image onto a depth reading at least one voxel farther than the centre.
    Everything else is unknown: behind a seen surface (the object's own back, or another
    object in front of it) or outside the image.

    The occupancy grid alone cannot tell a true silhouette from an edge where another object
    hides this one; this channel can, so the completion knows where the object cannot be and
    where it may go on out of sight. ``depth_m`` is the whole planar z-depth image (metres,
    0 or NaN = no reading); ``observed`` (the partial occupancy) is never free."""
    size = grid.size
    # camera coordinates of voxel centre (i, j, k) = origin + (i, j, k) · steps: an affine map,
    # summed by broadcasting (cheaper than a (size³, 3) matrix product, and single-threaded)
    camera_from_grid = np.linalg.inv(np.asarray(T_world_camera, dtype=np.float64)) @ \
        grid.world_from_grid
    steps = camera_from_grid[:3, :3].T.astype(np.float32)  # row a: one voxel along grid axis a
    origin = (camera_from_grid[:3, :3] @ np.full(3, 0.5) + camera_from_grid[:3, 3]
              ).astype(np.float32)
    n = np.arange(size, dtype=np.float32)
    cam = (origin + n[:, None, None, None] * steps[0] + n[None, :, None, None] * steps[1]
           + n[None, None, :, None] * steps[2])  # (size, size, size, 3)
    z = cam[..., 2]
    ahead = z > 1e-6
    safe_z = np.where(ahead, z, np.float32(1.0))
    u = np.rint(K[0, 0] * cam[..., 0] / safe_z + K[0, 2])
    v = np.rint(K[1, 1] * cam[..., 1] / safe_z + K[1, 2])
    depth = np.asarray(depth_m, dtype=np.float32)
    height, width = depth.shape[:2]
    inside = ahead & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    seen = np.full(z.shape, np.nan, dtype=np.float32)
    seen[inside] = depth[v[inside].astype(np.int64), u[inside].astype(np.int64)]
    with np.errstate(invalid="ignore"):
        free = inside & (seen > 0) & (z < seen - np.float32(grid.pitch))
    if observed is not None:  # an observed voxel is occupied, even where its centre projects
        free &= ~np.asarray(observed, dtype=bool)  # just past the silhouette
    return free
