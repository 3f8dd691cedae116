"""Geometric questions about the world asked while placing objects: footprints, what lies
under a point (vertical rays), top surfaces and edges, overlaps, falling off the table."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from . import world
from .world import TABLE_HALF_EXTENTS, Pose

STAGING_Z = -20.0  # bodies wait down here, out of the rays' way, one metre apart
FREE_TABLE_Z = 0.002  # footprint rays lower than this hit the bare table
TOUCH_M = 0.002  # surfaces closer than this touch


@dataclass(frozen=True)
class Footprint:
    """A body's axis-aligned bounding box relative to its centre, for one orientation."""

    lo: np.ndarray
    hi: np.ndarray

    def grid(self, xy: np.ndarray, n: int = 5, shrink: float = 1.0) -> np.ndarray:
        """n×n points covering the footprint (scaled by ``shrink``) with the body centred at
        ``xy``."""
        mid = xy + (self.lo[:2] + self.hi[:2]) / 2
        half = (self.hi[:2] - self.lo[:2]) / 2 * shrink
        gx, gy = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
        return mid + np.stack([gx.ravel(), gy.ravel()], axis=1) * half

    @property
    def area(self) -> float:
        return float(np.prod(self.hi[:2] - self.lo[:2]))

    @property
    def min_side(self) -> float:
        return float(np.min(self.hi[:2] - self.lo[:2]))

    @property
    def height(self) -> float:
        return float(self.hi[2] - self.lo[2])

    def reach(self, direction: np.ndarray) -> float:
        """Distance from the centre to the footprint's edge along a horizontal unit vector."""
        half = (self.hi[:2] - self.lo[:2]) / 2
        d = np.abs(direction)
        return float(min(half[i] / d[i] for i in range(2) if d[i] > 1e-9))


def centre(client: int, body: int) -> np.ndarray:
    return np.asarray(p.getBasePositionAndOrientation(body, physicsClientId=client)[0])


def aabb_corners(client: int, body: int) -> np.ndarray:
    """The 8 corners (8, 3) of the body's axis-aligned bounding box."""
    lo, hi = (np.asarray(v) for v in p.getAABB(body, physicsClientId=client))
    return np.array([np.where([i & 1, i & 2, i & 4], hi, lo) for i in range(8)])


def footprint(client: int, body: int) -> Footprint:
    lo, hi = (np.asarray(v) for v in p.getAABB(body, physicsClientId=client))
    c = centre(client, body)
    return Footprint(lo - c, hi - c)


def stage(client: int, body: int, quat: np.ndarray) -> None:
    """Park a body that is not placed (yet) below the world, apart from the others."""
    world.set_pose(client, body, Pose((float(body), 0.0, STAGING_Z), tuple(quat)))


def staged_footprint(client: int, body: int, quat: np.ndarray) -> Footprint:
    stage(client, body, quat)
    return footprint(client, body)


def ray_heights(client: int, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Height and body id of the first surface under each (x, y); −inf and −1 for misses."""
    hits = p.rayTestBatch([(x, y, 2.0) for x, y in xy], [(x, y, -1.0) for x, y in xy],
                          physicsClientId=client)
    ids = np.array([h[0] for h in hits])
    z = np.array([h[3][2] if h[0] >= 0 else -np.inf for h in hits])
    return z, ids


def top_height(client: int, body: int) -> float:
    """Height of the body's highest surface over the middle of its footprint (its top, or a
    container's floor)."""
    z, ids = ray_heights(client, footprint(client, body).grid(centre(client, body)[:2], 3, 0.5))
    mine = z[ids == body]
    return float(mine.max()) if mine.size else float(centre(client, body)[2])


def top_edge(client: int, body: int, out: np.ndarray, height: float) -> np.ndarray | None:
    """The point where the body's top (at ``height``) ends, going from its centre along the
    horizontal unit vector ``out``: the last of a row of vertical rays that still hits it."""
    c = centre(client, body)[:2]
    steps = np.arange(0.0, 0.4, 0.002)
    z, ids = ray_heights(client, c + steps[:, None] * out)
    on_top = (ids == body) & (z > height - 0.004)
    if not on_top[0]:
        return None
    last = int(np.argmin(on_top)) - 1 if not on_top.all() else len(steps) - 1
    return np.r_[c + steps[max(last, 0)] * out, height]


def is_free(client: int, fp: Footprint, xy: np.ndarray) -> bool:
    """Whether a footprint centred at ``xy`` covers only bare table."""
    z, _ = ray_heights(client, fp.grid(xy))
    return bool(np.all((z < FREE_TABLE_Z) & (z > -0.01)))


def on_table(client: int, body: int) -> bool:
    return bool(p.getAABB(body, physicsClientId=client)[0][2] < 0.01)


def penetrates(client: int, body: int, others: list[int], tolerance: float = 0.002) -> bool:
    return any(pt[8] < -tolerance for other in others
               for pt in p.getClosestPoints(body, other, 0.0, physicsClientId=client))


def touches(client: int, body: int, others: list[int]) -> bool:
    return any(p.getClosestPoints(body, other, TOUCH_M, physicsClientId=client)
               for other in others if other != body)


def fell_off_table(client: int, body: int) -> bool:
    """Centre below the table top, or beyond its edges."""
    c = centre(client, body)
    return bool(c[2] < 0.0 or np.any(np.abs(c[:2]) > np.asarray(TABLE_HALF_EXTENTS[:2])))
