"""Direct support relations from physics, with REGRAD's removal criterion.

``a`` rests on (or leans on) ``b`` when the two touch and taking ``b`` away makes ``a`` move:
``b`` is teleported far away inside a saved state, the world is simulated for a moment and
every object that touched ``b`` is checked for displacement; then the state is restored. So
leaning counts and side-by-side contact does not. Relations must form a DAG: when two objects
hold each other up (two planks leaning together) the edge whose child is *lower* relative to
its parent is dropped — we keep "the higher object rests on the lower one".
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

import pybullet as p
from scipy.spatial.transform import Rotation

from annotator.relation_graph import break_cycles as _break_cycles

TOUCH_DISTANCE_M = 0.002  # surfaces closer than this touch (contact margin in Bullet is ~mm)
MOVE_THRESHOLD_M = 0.002  # REGRAD: more than ~2 mm of motion means "was supported"
TURN_THRESHOLD_RAD = math.radians(2.0)
REMOVAL_SECONDS = 0.5
PARKING = (0.0, 0.0, -100.0)  # where a removed supporter waits (nothing else is there)
CHUNK_STEPS = 12
QUIET_AFTER_S = 0.15  # an unsupported object is moving faster than QUIET_SPEED by then
QUIET_SPEED = 5e-3  # m/s (angular speed counted at 5 cm from the centre)


def touching_pairs(client: int, bodies: Sequence[int], distance: float = TOUCH_DISTANCE_M
                   ) -> list[tuple[int, int]]:
    """Pairs (a, b), a before b in ``bodies``, whose surfaces are within ``distance``."""
    boxes = [np.asarray(p.getAABB(b, physicsClientId=client)) for b in bodies]
    pairs = []
    for i, a in enumerate(bodies):
        for j in range(i + 1, len(bodies)):
            # Cheap bounding-box test first; the exact closest-point query only for candidates.
            if (np.any(boxes[i][0] > boxes[j][1] + distance)
                    or np.any(boxes[j][0] > boxes[i][1] + distance)):
                continue
            if p.getClosestPoints(a, bodies[j], distance, physicsClientId=client):
                pairs.append((a, bodies[j]))
    return pairs


def _poses(client: int, bodies: Sequence[int]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for b in bodies:
        pos, quat = p.getBasePositionAndOrientation(b, physicsClientId=client)
        out[b] = (np.asarray(pos), np.asarray(quat))
    return out


def moved(before: tuple[np.ndarray, np.ndarray], after: tuple[np.ndarray, np.ndarray],
          threshold_m: float = MOVE_THRESHOLD_M, threshold_rad: float = TURN_THRESHOLD_RAD) -> bool:
    """Whether a pose changed by more than the thresholds (position or rotation angle)."""
    if np.linalg.norm(after[0] - before[0]) > threshold_m:
        return True
    turn = (Rotation.from_quat(after[1]) * Rotation.from_quat(before[1]).inv()).magnitude()
    return bool(turn > threshold_rad)


def removal_effects(client: int, supporter: int, candidates: Sequence[int],
                    seconds: float = REMOVAL_SECONDS) -> list[int]:
    """The ``candidates`` that move when ``supporter`` is taken away. The world is unchanged
    afterwards (saveState/restoreState; ``removeBody`` could not be undone)."""
    state = p.saveState(physicsClientId=client)
    try:
        before = _poses(client, candidates)
        p.resetBasePositionAndOrientation(supporter, PARKING, (0, 0, 0, 1), physicsClientId=client)
        p.resetBaseVelocity(supporter, (0, 0, 0), (0, 0, 0), physicsClientId=client)
        dt = p.getPhysicsEngineParameters(physicsClientId=client)["fixedTimeStep"]
        steps, total = 0, int(round(seconds / dt))
        gone: set[int] = set()
        while steps < total:
            for _ in range(CHUNK_STEPS):
                p.stepSimulation(physicsClientId=client)
            steps += CHUNK_STEPS
            after = _poses(client, candidates)
            gone |= {c for c in candidates if moved(before[c], after[c])}
            # Stop early when every candidate has moved, or when the ones left are still at
            # rest well after the supporter vanished (anything unsupported is falling by then).
            if len(gone) == len(candidates) or (steps * dt >= QUIET_AFTER_S and all(
                    _speed(client, c) < QUIET_SPEED for c in candidates if c not in gone)):
                break
        return [c for c in candidates if c in gone]
    finally:
        p.restoreState(state, physicsClientId=client)
        p.removeState(state, physicsClientId=client)


def _speed(client: int, body: int) -> float:
    lin, ang = p.getBaseVelocity(body, physicsClientId=client)
    return float(np.linalg.norm(lin) + 0.05 * np.linalg.norm(ang))


def removal_dependencies(client: int, bodies: Sequence[int]) -> list[tuple[int, int]]:
    """Raw (child, parent) edges: the child touches the parent and moves without it. May
    contain cycles; see :func:`break_cycles`."""
    neighbours: dict[int, list[int]] = {b: [] for b in bodies}
    for a, b in touching_pairs(client, bodies):
        neighbours[a].append(b)
        neighbours[b].append(a)
    edges = []
    for parent in bodies:
        if neighbours[parent]:
            moved_children = removal_effects(client, parent, neighbours[parent])
            edges += [(child, parent) for child in moved_children]
    return edges


def break_cycles(edges: Sequence[tuple[int, int]], height: dict[int, float]
                 ) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """(kept, dropped): removes, while a cycle exists, the cycle edge whose child is lowest
    relative to its parent (ties: the larger child id), so the higher object keeps resting on
    the lower one. Deterministic for given inputs."""
    return _break_cycles(edges, lambda e: (height[e[0]] - height[e[1]], -e[0]))


def support_relations(client: int, body_ids: Sequence[int]) -> list[tuple[int, int]]:
    """Direct support relations (child, parent) among ``body_ids``, acyclic, sorted. The
    world must be at rest; it is left exactly as it was."""
    edges = removal_dependencies(client, body_ids)
    height = {b: p.getBasePositionAndOrientation(b, physicsClientId=client)[0][2] for b in body_ids}
    kept, _ = break_cycles(edges, height)
    return sorted(kept)
