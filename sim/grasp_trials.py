"""One simulated grasp trial with the floating Panda hand: approach, close, lift, judge.

Every trial starts from the same saved world state (``p.saveState`` of the rebuilt scene with
the parked hand in it) and leaves it unchanged for the next, so trials are independent and a
scene's results depend only on its candidates. Success follows the public simulated benchmarks
(seed 003's environment, VGN): after lifting, both fingers touch the target and nothing else,
the fingers are still more than 10 % open, the target came up with the hand, and no other
object came along with it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from . import world
from .grasp_candidates import Candidate, hand_pose
from .panda_hand import FINGERS, MAX_OPENING_M, Hand

DEPTHS_M = (0.098, 0.104, 0.110)  # grasp centre along the hand's z: deepest first, the tip last
APPROACH_M = 0.08  # start this far back along the approach direction
LIFT_M = 0.15
APPROACH_STEPS, CLOSE_STEPS, LIFT_STEPS, HOLD_STEPS = 36, 60, 72, 24  # at 240 Hz
SOLVER_ITERATIONS = 20  # fewer than the generator's 50: grasps do not need stacks that still
NEIGHBOUR_M = 0.12  # bodies farther than this from the target cannot meet the hand
MIN_OPENING = 0.1 * MAX_OPENING_M
DISTURB_M = 0.02  # another object moved this far while grasping: the grasp disturbs the scene

HELD, COLLISION, MISSED, DISTURBED, DROPPED, OTHER_CONTACT, OTHER_LIFTED = (
    "held", "collision", "missed", "disturbed", "dropped", "touches another object",
    "another object came along")


@dataclass(frozen=True)
class TrialResult:
    """``simulated``: False when the hand collided at the pre-grasp or grasp pose, so no physics
    ran. ``contacts``: one point per finger on the target, in the world as saved (the target's
    pose before the trial), for successful trials."""

    success: bool
    reason: str
    simulated: bool
    contacts: tuple[np.ndarray, np.ndarray] | None = None
    opening: float = 0.0


def _collides(client: int, hand: Hand, bodies: list[int]) -> bool:
    return any(p.getClosestPoints(hand.body, b, 0.0, physicsClientId=client) for b in bodies)


def _finger_contacts(client: int, hand: Hand, target: int) -> list[np.ndarray]:
    """Mean contact point on the target of each finger touching it."""
    out = []
    for j in FINGERS:
        pts = p.getContactPoints(hand.body, target, linkIndexA=j, physicsClientId=client)
        if pts:
            out.append(np.mean([c[6] for c in pts], axis=0))
    return out


def _to_saved_frame(point: np.ndarray, now: world.Pose, saved: world.Pose) -> np.ndarray:
    """Move a point on the body from its current pose back to its saved pose."""
    local = Rotation.from_quat(now.quaternion_xyzw).inv().apply(point - np.array(now.position))
    return Rotation.from_quat(saved.quaternion_xyzw).apply(local) + np.array(saved.position)


def _moved(a: world.Pose, b: world.Pose) -> float:
    return float(np.linalg.norm(np.subtract(a.position, b.position)))


def neighbours(client: int, target: int, bodies: list[int], reach: float = NEIGHBOUR_M,
               touch: float = 0.005) -> list[int]:
    """The bodies a trial can involve: those closer than ``reach`` to the target, and
    everything they rest on or lean on (touching, transitively), so none loses its support."""
    kept = [b for b in bodies if b != target
            and p.getClosestPoints(target, b, reach, physicsClientId=client)]
    frontier = list(kept)
    while frontier:
        k = frontier.pop()
        for b in bodies:
            if b != target and b not in kept and p.getClosestPoints(k, b, touch,
                                                                     physicsClientId=client):
                kept.append(b)
                frontier.append(b)
    return kept


def run_trial(client: int, hand: Hand, state: int, target: int, others: list[int],
              candidate: Candidate) -> TrialResult:
    """Try ``candidate`` on ``target`` from saved ``state``; ``others`` are every other body
    (table included). The world is left in an arbitrary state: restore ``state`` to reuse it."""
    p.restoreState(state, physicsClientId=client)
    everything = others + [target]
    for depth in DEPTHS_M:
        position, quat = hand_pose(candidate, depth)
        hand.place(position, quat, MAX_OPENING_M)
        if _collides(client, hand, everything):
            continue
        start = position - APPROACH_M * candidate.approach
        hand.place(start, quat, MAX_OPENING_M)
        if not _collides(client, hand, everything):
            break
    else:
        p.restoreState(state, physicsClientId=client)
        return TrialResult(False, COLLISION, simulated=False)

    saved = {b: world.body_pose(client, b) for b in everything}
    for k in range(1, APPROACH_STEPS + 1):
        hand.move(start + (position - start) * k / APPROACH_STEPS, quat)
        p.stepSimulation(physicsClientId=client)
    hand.drive_fingers(0.0)
    world.step(client, CLOSE_STEPS)
    touching = _finger_contacts(client, hand, target)
    if len(touching) < 2 or hand.opening() < MIN_OPENING:
        return TrialResult(False, MISSED, simulated=True, opening=hand.opening())
    now = world.body_pose(client, target)
    contacts = tuple(_to_saved_frame(c, now, saved[target]) for c in touching)
    if any(_moved(saved[b], world.body_pose(client, b)) > DISTURB_M for b in others):
        return TrialResult(False, DISTURBED, simulated=True)

    for k in range(1, LIFT_STEPS + 1):
        rise = LIFT_M * (1 - np.cos(np.pi * k / LIFT_STEPS)) / 2  # smooth start and stop
        hand.move(position + np.array([0.0, 0.0, rise]), quat)
        p.stepSimulation(physicsClientId=client)
    world.step(client, HOLD_STEPS)
    opening = hand.opening()
    lifted = world.body_pose(client, target).position[2] - saved[target].position[2]
    if (lifted < 0.5 * LIFT_M or len(_finger_contacts(client, hand, target)) < 2
            or opening < MIN_OPENING):
        return TrialResult(False, DROPPED, simulated=True, opening=opening)
    if any(p.getContactPoints(hand.body, b, physicsClientId=client) for b in others):
        return TrialResult(False, OTHER_CONTACT, simulated=True, opening=opening)
    if any(world.body_pose(client, b).position[2] - saved[b].position[2] > DISTURB_M
           for b in others):
        return TrialResult(False, OTHER_LIFTED, simulated=True, opening=opening)
    return TrialResult(True, HELD, simulated=True, contacts=contacts, opening=opening)
