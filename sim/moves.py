"""The placement moves: where one new object goes relative to those already placed.

Each move either puts the new body somewhere (returns True) or leaves it in staging (False):
on the free table; side by side with an object on the table (touching, or with a gap); stacked
on or into an object; bridging two objects of similar height; leaning on an object's top edge;
or beside a supporter of the same height, far enough for a waiting spanner to bridge ("pair").
Objects are dropped from just above whatever is under their footprint, so nothing starts
interpenetrating; physics decides where they end up.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from . import world
from .catalog import Category, ObjectSpec, RestPose
from .probes import (Footprint, centre, footprint, is_free, on_table, penetrates, ray_heights,
                     stage, staged_footprint, top_edge, top_height)
from .world import TABLE_HALF_EXTENTS, Pose

DROP_GAP_M = 0.003  # objects start this far above what is under them
TABLE_TRIES = 30  # random spots tried for a free place on the table
MAX_SUPPORT_HEIGHT_M = 0.25  # nothing is put on tops higher than this (keeps piles in view)
STACK_OFFSET = 0.35  # largest offset from a base's centre, as a share of its half size
BRIDGE_STEP_M = 0.04  # the two supporters of a bridge differ in height by less than this
BRIDGE_OVERLAP_M = 0.03  # how far a bridge reaches onto each supporter's top
BRIDGE_COVER = 0.6  # largest share of a supporter's top a bridge may cover along its axis


@dataclass(frozen=True)
class Item:
    """An object of the scene being built: its body, what it is and how it was turned."""

    body: int
    spec: ObjectSpec
    cat: Category
    pose: RestPose
    quat: np.ndarray


def yawed(pose: RestPose, yaw: float) -> np.ndarray:
    """The rest pose turned by ``yaw`` about the vertical, as a quaternion (x, y, z, w)."""
    return (Rotation.from_euler("z", yaw) * Rotation.from_euler("xyz", pose.rpy)).as_quat()


def drop(client: int, body: int, quat: np.ndarray, xy: np.ndarray, others: list[int]) -> bool:
    """Put ``body`` just above whatever is under its footprint at ``xy``. False (and the body
    back in staging) when it would still overlap something, e.g. between two rays."""
    fp = staged_footprint(client, body, quat)
    z, _ = ray_heights(client, fp.grid(xy))
    floor = max(float(z.max()), 0.0)
    world.set_pose(client, body, Pose((float(xy[0]), float(xy[1]), floor + DROP_GAP_M - fp.lo[2]),
                                      tuple(quat)))
    if penetrates(client, body, others):
        stage(client, body, quat)
        return False
    return True


def _bodies(placed: list[Item]) -> list[int]:
    return [q.body for q in placed]


def _pick(rng: np.random.Generator, options: list):
    return options[int(rng.integers(len(options)))]


def _flat_table_tops(client: int, placed: list[Item]) -> list[tuple[Item, float]]:
    """Objects standing on the table with a flat top (no containers), and their top heights."""
    return [(q, top_height(client, q.body)) for q in placed
            if q.pose.flat_top and not q.cat.container and on_table(client, q.body)]


# -- table and side ----------------------------------------------------------------------------
def move_table(rng: np.random.Generator, client: int, new: Item, placed: list[Item],
               radius: float) -> bool:
    fp = staged_footprint(client, new.body, new.quat)
    for _ in range(TABLE_TRIES):
        r, a = radius * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
        xy = np.array([r * math.cos(a), r * math.sin(a)])
        if is_free(client, fp, xy):
            return drop(client, new.body, new.quat, xy, _bodies(placed))
    return False


def move_side(rng: np.random.Generator, client: int, new: Item, placed: list[Item],
              radius: float) -> bool:
    anchors = [q for q in placed if on_table(client, q.body)]
    if not anchors:
        return False
    anchor = _pick(rng, anchors)
    # Touching neighbours are the hard negatives; a gap leaves room for a bridge later.
    gap = 0.001 if rng.uniform() < 0.5 else rng.uniform(0.02, 0.07)
    a = rng.uniform(0.0, 2.0 * math.pi)
    u = np.array([math.cos(a), math.sin(a)])
    fp = staged_footprint(client, new.body, new.quat)
    xy = centre(client, anchor.body)[:2] + u * (footprint(client, anchor.body).reach(u)
                                                + fp.reach(u) + gap)
    if np.linalg.norm(xy) > radius + 0.1 or not is_free(client, fp, xy):
        return False
    return drop(client, new.body, new.quat, xy, _bodies(placed))


# -- stack ---------------------------------------------------------------------------------------
def can_carry(base_fp: Footprint, base: Item, new_fp: Footprint, new: Item) -> bool:
    """Whether ``new`` may be stacked on ``base``: the base is not much narrower (or the new
    object tips off), balls only go into containers, things put into a container fit, and flat
    objects (boxes, books, trays) cover at most half of the base (they would hide it)."""
    if base_fp.min_side < 0.6 * new_fp.min_side or (new.pose.rolls and not base.cat.container):
        return False
    if new.pose.flat_top:
        ratio = 2.0  # at least half of the base's top stays in view
    elif base.cat.container:
        ratio = 1.5  # it fits inside
    else:
        ratio = 0.35
    return base_fp.area >= ratio * new_fp.area


def move_stack(rng: np.random.Generator, client: int, new: Item, placed: list[Item]) -> bool:
    new_fp = staged_footprint(client, new.body, new.quat)
    options = [q for q in placed
               if q.pose.flat_top and can_carry(footprint(client, q.body), q, new_fp, new)
               and top_height(client, q.body) < MAX_SUPPORT_HEIGHT_M]
    if not options:
        return False
    base = _pick(rng, options)
    fp = footprint(client, base.body)
    # Off-centre (the centre of mass stays over the base) so the base shows around it.
    xy = (centre(client, base.body)[:2] + (fp.lo[:2] + fp.hi[:2]) / 2
          + rng.uniform(-STACK_OFFSET, STACK_OFFSET, size=2) * (fp.hi[:2] - fp.lo[:2]) / 2)
    return drop(client, new.body, new.quat, xy, _bodies(placed))


# -- bridge and pair -------------------------------------------------------------------------------
def long_side(spec: ObjectSpec) -> float:
    """Longest horizontal size of a spanner (book, block, tray: x; plate: its diameter)."""
    params = spec.asset["params"]
    return (float(params["x"]) if "x" in params else 2.0 * float(params["radius"])) * spec.scale


def bridge_fits(length: float, gap: float, reach_a: float, reach_b: float) -> bool:
    """A spanner of ``length`` centred over the gap rests at least ``BRIDGE_OVERLAP_M`` (or two
    thirds of the half top, if smaller) on each supporter, and covers at most ``BRIDGE_COVER``
    of either top along its axis (so the supporters stay visible)."""
    on_each = length / 2 - gap / 2
    if gap < 0.0 or on_each < max(min(BRIDGE_OVERLAP_M, r * 2 / 3) for r in (reach_a, reach_b)):
        return False
    return on_each <= BRIDGE_COVER * 2 * min(reach_a, reach_b)


def move_bridge(rng: np.random.Generator, client: int, new: Item, placed: list[Item]) -> bool:
    if not new.cat.bridge:
        return False
    length = long_side(new.spec)
    tops = _flat_table_tops(client, placed)
    pairs = []
    for i, (a, ha) in enumerate(tops):
        for b, hb in tops[i + 1:]:
            ca, cb = centre(client, a.body)[:2], centre(client, b.body)[:2]
            d = float(np.linalg.norm(cb - ca))
            if abs(ha - hb) >= BRIDGE_STEP_M or d < 1e-6:
                continue
            u = (cb - ca) / d
            ra, rb = footprint(client, a.body).reach(u), footprint(client, b.body).reach(-u)
            if bridge_fits(length, d - ra - rb, ra, rb):
                pairs.append((ca, cb, ca + u * (ra + (d - ra - rb) / 2)))  # over the gap's middle
    if not pairs:
        return False
    ca, cb, middle = _pick(rng, pairs)
    quat = yawed(new.pose, math.atan2(cb[1] - ca[1], cb[0] - ca[0]))  # long side along the gap
    return drop(client, new.body, quat, middle, _bodies(placed))


def move_pair(rng: np.random.Generator, client: int, new: Item, placed: list[Item],
              radius: float, spanner: Item | None) -> bool:
    """Put a supporter beside one of about the same height, with a gap that the waiting
    ``spanner`` can bridge — as wide as it can take, so it covers little of their tops."""
    if spanner is None:
        return False
    fp = staged_footprint(client, new.body, new.quat)
    anchors = [q for q, h in _flat_table_tops(client, placed) if abs(h - fp.height) < BRIDGE_STEP_M]
    if not anchors:
        return False
    anchor = _pick(rng, anchors)
    length = long_side(spanner.spec)
    a = rng.uniform(0.0, 2.0 * math.pi)
    u = np.array([math.cos(a), math.sin(a)])
    ra, rb = footprint(client, anchor.body).reach(u), fp.reach(-u)
    gap = length - 2 * BRIDGE_OVERLAP_M - rng.uniform(0.005, 0.015)
    if gap < 0.005 or not bridge_fits(length, gap, ra, rb):
        return False
    xy = centre(client, anchor.body)[:2] + u * (ra + gap + rb)
    if np.linalg.norm(xy) > radius + 0.1 or not is_free(client, fp, xy):
        return False
    return drop(client, new.body, new.quat, xy, _bodies(placed))


# -- lean ----------------------------------------------------------------------------------------
def lean_pose(edge: np.ndarray, out: np.ndarray, length: float, thick: float, u: float) -> Pose:
    """Pose of a plank (a box, long axis x, thickness z) whose lower end stands on the table and
    whose underside rests, at fraction ``u`` of its length, on ``edge`` (a point at the top edge
    of the supporter; ``out`` the horizontal unit vector pointing away from the supporter)."""
    theta = math.asin(edge[2] / (u * length))
    foot = np.r_[edge[:2] + out * u * length * math.cos(theta), 0.0]
    along = np.r_[-out * math.cos(theta), math.sin(theta)]  # up the plank, towards the edge
    normal = np.r_[out * math.sin(theta), math.cos(theta)]  # the plank's upper face
    position = foot + along * length / 2 + normal * (thick / 2 + DROP_GAP_M)
    R = np.column_stack([along, np.cross(normal, along), normal])
    return Pose(tuple(float(v) for v in position),
                tuple(float(v) for v in Rotation.from_matrix(R).as_quat()))


def move_lean(rng: np.random.Generator, client: int, new: Item, placed: list[Item]) -> bool:
    if not new.cat.lean:
        return False
    params = new.spec.asset["params"]
    length, thick = params["x"] * new.spec.scale, params["z"] * new.spec.scale
    tops = _flat_table_tops(client, placed)
    if not tops:
        return False
    base, h = _pick(rng, tops)
    u = rng.uniform(0.6, 0.85)
    if not 0.02 < h < 0.9 * u * length:
        return False  # too low to lean on, or too high for this plank
    a = rng.uniform(0.0, 2.0 * math.pi)
    out = np.array([math.cos(a), math.sin(a)])
    edge = top_edge(client, base.body, out, h)
    if edge is None:
        return False
    pose = lean_pose(edge, out, length, thick, u)
    if np.any(np.abs(pose.position[:2]) > np.asarray(TABLE_HALF_EXTENTS[:2]) - 0.05):
        return False
    world.set_pose(client, new.body, pose)
    if penetrates(client, new.body, _bodies(placed)):
        stage(client, new.body, np.asarray(pose.quaternion_xyzw))
        return False
    return True


def try_move(move: str, rng: np.random.Generator, client: int, new: Item, placed: list[Item],
             radius: float, spanner: Item | None = None) -> bool:
    """Make ``move`` for ``new``; ``radius`` bounds the table region, ``spanner`` is the object
    a "pair" move prepares for."""
    if move == "table":
        return move_table(rng, client, new, placed, radius)
    if move == "side":
        return move_side(rng, client, new, placed, radius)
    if move == "stack":
        return move_stack(rng, client, new, placed)
    if move == "bridge":
        return move_bridge(rng, client, new, placed)
    if move == "lean":
        return move_lean(rng, client, new, placed)
    if move == "pair":
        return move_pair(rng, client, new, placed, radius, spanner)
    raise ValueError(f"unknown move {move!r}")
