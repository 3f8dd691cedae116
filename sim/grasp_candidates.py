"""Antipodal two-finger grasp candidates on an object's collision shape as built in the world.

Surface points and normals come from rays cast at the body from all around it, so they lie on
the exact collision geometry PyBullet simulates (primitive compounds, convex hulls, boxes) and
only on surface a finger could reach: faces resting on the table or pressed against a
neighbour are hit by no ray. Each point's partner is where a second ray, cast back at it from
one gripper opening behind it, first meets the body — where the other finger would touch when
closing (this finds both faces of a thin bowl wall, which random pairs of samples rarely do).
A pair is a candidate when both normals lie inside a friction cone around the line joining the
points and they are closer than the gripper's opening; the approach direction is perpendicular
to that line, from above or from the camera's side.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from .panda_hand import MAX_OPENING_M

CONE_DEG = 15.0  # normals within this of the closing line (friction 0.8 would allow ~38°)
MIN_WIDTH_M = 0.004
CLEARANCE_M = 0.004  # the open fingers need this much room around the object
MAX_APPROACH_TILT_DEG = 60.0  # approach at most this far from straight down
RAY_MARGIN_M = 0.03


@dataclass(frozen=True)
class Candidate:
    """Two contact points on the object (world), the closing axis from the first to the
    second, and the approach direction (unit, towards the object, perpendicular to the axis)."""

    p1: np.ndarray
    p2: np.ndarray
    approach: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        return (self.p1 + self.p2) / 2

    @property
    def axis(self) -> np.ndarray:
        v = self.p2 - self.p1
        return v / np.linalg.norm(v)

    @property
    def width(self) -> float:
        return float(np.linalg.norm(self.p2 - self.p1))


# -- pure geometry ------------------------------------------------------------------------------
def antipodal_mask(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray,
                   max_width: float = MAX_OPENING_M - CLEARANCE_M, cone_deg: float = CONE_DEG,
                   min_width: float = MIN_WIDTH_M) -> np.ndarray:
    """Which point pairs (N, 3) with outward unit normals (N, 3) two parallel fingers can
    squeeze: distance in [min_width, max_width] and both normals within ``cone_deg`` of the
    line between the points, pointing away from each other."""
    v = p2 - p1
    dist = np.linalg.norm(v, axis=-1)
    u = v / np.maximum(dist, 1e-12)[..., None]
    cos_cone = np.cos(np.radians(cone_deg))
    # The finger at p1 pushes along +u, so p1's outward normal points along −u, p2's along +u.
    return ((np.sum(u * n1, axis=-1) <= -cos_cone) & (np.sum(u * n2, axis=-1) >= cos_cone)
            & (dist >= min_width) & (dist <= max_width))


def rotated_about(axis: np.ndarray, direction: np.ndarray, degrees: float) -> np.ndarray:
    return Rotation.from_rotvec(axis * np.radians(degrees)).apply(direction)


def approach_for(axis: np.ndarray, preferred: np.ndarray,
                 max_tilt_deg: float = MAX_APPROACH_TILT_DEG) -> np.ndarray | None:
    """The direction perpendicular to the closing ``axis`` nearest to ``preferred``, or None
    when it is more than ``max_tilt_deg`` from straight down (a closing axis near vertical)."""
    d = preferred - np.dot(preferred, axis) * axis
    norm = np.linalg.norm(d)
    if norm < 1e-6:
        return None
    d = d / norm
    if -d[2] < np.cos(np.radians(max_tilt_deg)):
        return None
    return d


def hand_pose(candidate: Candidate, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """(position, quaternion xyzw) of the hand frame putting the candidate's centre ``depth``
    along the hand's z (approach) axis, with the hand's y axis along the closing axis."""
    z = candidate.approach
    y = candidate.axis
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1)
    return candidate.centre - depth * z, Rotation.from_matrix(R).as_quat()


def preferred_direction(rng: np.random.Generator, towards_object: np.ndarray,
                        jitter_deg: float = 15.0) -> np.ndarray:
    """A random blend of straight down and the camera's viewing ray, slightly perturbed."""
    w = rng.uniform(0.0, 1.0)
    d = (1 - w) * np.array([0.0, 0.0, -1.0]) + w * towards_object
    d = d / np.linalg.norm(d)
    axis = np.cross(d, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, jitter_deg))
    return Rotation.from_rotvec(axis * angle).apply(d)


# -- on a body in the world -------------------------------------------------------------------
def surface_samples(client: int, body: int, rng: np.random.Generator, n_rays: int = 384
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) and outward unit normals (M, 3) where rays from a sphere around the body,
    aimed at random points of its bounding box, hit it first."""
    # Rays query the broadphase, whose boxes are only refreshed by collision detection: after a
    # restoreState or a teleport they would still describe the old poses.
    p.performCollisionDetection(physicsClientId=client)
    lo, hi = (np.array(v) for v in p.getAABB(body, physicsClientId=client))
    centre = (lo + hi) / 2
    radius = np.linalg.norm(hi - lo) / 2 + RAY_MARGIN_M
    dirs = rng.normal(size=(n_rays, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    starts = centre + radius * dirs
    aims = lo + rng.uniform(size=(n_rays, 3)) * (hi - lo)
    ends = starts + 2 * radius * (aims - starts) / np.linalg.norm(aims - starts, axis=1,
                                                                  keepdims=True)
    return _hits_on(client, body, starts, ends)


def opposite_points(client: int, body: int, points: np.ndarray, normals: np.ndarray,
                    reach: float = MAX_OPENING_M + 0.01) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
    """For each surface point, where the other finger meets the body when closing on it: the
    first hit of a ray from ``reach`` behind the point (along the inward normal) back towards
    it. Returns (found mask (M,), points (K, 3), normals (K, 3)) for the points where that
    first hit is on the body itself."""
    if len(points) == 0:
        return np.zeros(0, bool), np.zeros((0, 3)), np.zeros((0, 3))
    starts = points - reach * normals
    ends = points + 0.001 * normals
    hits = p.rayTestBatch(starts.tolist(), ends.tolist(), numThreads=1, physicsClientId=client)
    found = np.array([h[0] == body for h in hits])
    pts = np.array([h[3] for h, f in zip(hits, found) if f], dtype=float).reshape(-1, 3)
    nrm = np.array([h[4] for h, f in zip(hits, found) if f], dtype=float).reshape(-1, 3)
    return found, pts, nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)


def _hits_on(client: int, body: int, starts: np.ndarray, ends: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    hits = p.rayTestBatch(starts.tolist(), ends.tolist(), numThreads=1, physicsClientId=client)
    pts = [h[3] for h in hits if h[0] == body]
    nrm = [h[4] for h in hits if h[0] == body]
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3))
    normals = np.array(nrm, dtype=float)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return np.array(pts, dtype=float), normals


def sample_candidates(client: int, body: int, rng: np.random.Generator, n: int,
                      camera_position: np.ndarray, n_rays: int = 384) -> list[Candidate]:
    """Up to ``n`` distinct antipodal candidates on ``body`` in random order: each surface
    sample paired with the point opposite it (:func:`opposite_points`)."""
    points, normals = surface_samples(client, body, rng, n_rays)
    found, opp, opp_normals = opposite_points(client, body, points, normals)
    points, normals = points[found], normals[found]
    ok = antipodal_mask(points, normals, opp, opp_normals)
    out: list[Candidate] = []
    for k in rng.permutation(np.flatnonzero(ok)):
        p1, p2 = points[k], opp[k]
        if rng.uniform() < 0.5:  # the hand is symmetric; vary which finger takes which point
            p1, p2 = p2, p1
        centre = (p1 + p2) / 2
        axis = (p2 - p1) / np.linalg.norm(p2 - p1)
        towards = centre - camera_position
        approach = approach_for(axis, preferred_direction(rng, towards / np.linalg.norm(towards)))
        if approach is None:
            continue
        cand = Candidate(p1, p2, approach)
        if any(_similar(cand, c) for c in out):
            continue
        out.append(cand)
        if len(out) >= n:
            break
    return out


def _similar(a: Candidate, b: Candidate, distance_m: float = 0.004, angle_deg: float = 10.0
             ) -> bool:
    cos = np.cos(np.radians(angle_deg))
    return (np.linalg.norm(a.centre - b.centre) < distance_m
            and abs(np.dot(a.axis, b.axis)) > cos and np.dot(a.approach, b.approach) > cos)
