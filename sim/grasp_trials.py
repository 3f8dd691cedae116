"""One simulated grasp trial with the floating Panda hand: approach, close, lift, judge.

Every trial starts from the same saved world state (``p.saveState`` of the rebuilt scene with
the parked hand in it), so the scene is the same for every trial (to the last bits: Bullet's
warm-start caches survive ``restoreState``) and a scene's results depend only on its
candidates, tried in order. Success follows the public simulated benchmarks
(seed 003's environment, VGN): after lifting, both fingers touch the target and nothing else,
the fingers have not closed on each other, the target came up with the hand, and no other
object came along with it. VGN judges by the opening alone (held = still more than 10 % open,
8 mm here) because it does not look at contacts; this judge does, so the opening only has to
rule out fingers closed onto each other. The 10 % rule counted rim pinches of bowls and trays
(their walls are 6–9 mm across horizontally) as drops while both fingers held the object well
clear of the table (docs/notes/session-13.md).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from . import world
from .grasp_candidates import MAX_APPROACH_TILT_DEG, Candidate, hand_pose, rotated_about
from .panda_hand import FINGERS, MAX_OPENING_M, Hand

DEPTHS_M = (0.100, 0.106)  # grasp centre along the hand's z (the pads span 0.095–0.112)
APPROACH_TURNS_DEG = (25.0, -25.0, 50.0, -50.0)  # other approaches tried for the same contacts
APPROACH_M = 0.06  # start this far back along the approach direction
LIFT_M = 0.12
APPROACH_STEPS, CLOSE_STEPS, LIFT_STEPS, HOLD_STEPS = 24, 40, 60, 18  # at 240 Hz: 0.6 s
SOLVER_ITERATIONS = 20  # the generator's 50 keep stacks still for seconds; a trial is 0.6 s
NEIGHBOUR_M = 0.12  # bodies farther than this from the target cannot meet the hand
MIN_OPENING = 0.003  # fingers closer than this have closed on each other, not on an object
DISTURB_M = 0.02  # another object moved this far while grasping: the grasp disturbs the scene

HELD, COLLISION, MISSED, DISTURBED, DROPPED, OTHER_CONTACT, OTHER_LIFTED = (
    "held", "collision", "missed", "disturbed", "dropped", "touches another object",
    "another object came along")


@dataclass(frozen=True)
class TrialResult:
    """``simulated``: False when the hand collided at the pre-grasp or grasp pose, so no physics
    ran. ``contacts``: the mean simulated contact point of each finger on the target, moved back
    to the target's saved pose, for successful trials."""

    success: bool
    reason: str
    simulated: bool
    contacts: tuple[np.ndarray, np.ndarray] | None = None
    opening: float = 0.0
    candidate: Candidate | None = None  # as tried (its approach may differ from the sampled)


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


def approach_options(candidate: Candidate) -> list[Candidate]:
    """The candidate, then the same contacts approached from directions turned about the
    closing axis (alternating sides, farther each time), as long as they still come from
    above (:data:`MAX_APPROACH_TILT_DEG` from straight down at most)."""
    out = [candidate]
    limit = np.cos(np.radians(MAX_APPROACH_TILT_DEG))
    for degrees in APPROACH_TURNS_DEG:
        d = rotated_about(candidate.axis, candidate.approach, degrees)
        if -d[2] >= limit:
            out.append(replace(candidate, approach=d))
    return out


def _free_approach(client: int, hand: Hand, candidate: Candidate, bodies: list[int],
                   search: bool = True) -> tuple[Candidate, np.ndarray, np.ndarray] | None:
    """The first (approach, depth) whose grasp and pre-grasp poses are collision-free with the
    fingers open: (candidate with that approach, hand position, quaternion), or None. Without
    ``search`` only the candidate's own approach is tried."""
    options = approach_options(candidate) if search else [candidate]
    for option in options:
        for depth in DEPTHS_M:
            position, quat = hand_pose(option, depth)
            hand.place(position, quat, MAX_OPENING_M)
            if _collides(client, hand, bodies):
                continue
            hand.place(position - APPROACH_M * option.approach, quat, MAX_OPENING_M)
            if not _collides(client, hand, bodies):
                return option, position, quat
    return None


def run_trial(client: int, hand: Hand, state: int, target: int, others: list[int],
              candidate: Candidate, search: bool = True) -> TrialResult:
    """Try ``candidate`` on ``target`` from saved ``state``; ``others`` are every other body
    (table included). Depths along the approach are tried until one is collision-free, and
    with ``search`` other approach directions about the closing axis too
    (:func:`approach_options`). The world is left in an arbitrary state: restore ``state`` to
    reuse it."""
    p.restoreState(state, physicsClientId=client)
    everything = others + [target]
    free = _free_approach(client, hand, candidate, everything, search)
    if free is None:
        return TrialResult(False, COLLISION, simulated=False)
    candidate, position, quat = free
    start = position - APPROACH_M * candidate.approach
    hand.place(start, quat, MAX_OPENING_M)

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
    return TrialResult(True, HELD, simulated=True, contacts=contacts, opening=opening,
                       candidate=candidate)
