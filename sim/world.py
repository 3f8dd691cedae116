"""The PyBullet world: a deterministic reset, the table, object bodies and stepping to rest.

The table is a finite static slab whose top is the plane z = 0, centred on the world origin,
so objects can fall off its edges. Everything runs in ``p.DIRECT`` (no display).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from .assets import create_shapes
from .catalog import ObjectSpec

TIME_STEP = 1.0 / 240.0
SOLVER_ITERATIONS = 50
TABLE_HALF_EXTENTS = (0.4, 0.4, 0.025)  # a 0.8 × 0.8 m table top, 5 cm thick
TABLE_FRICTION = 0.8
FRICTION_ANCHOR = 1  # Bullet's positional friction correction: stops leaning planks creeping
REST_SPEED = 1e-3  # m/s: when no point of any body moves faster, the world is at rest


@dataclass(frozen=True)
class Pose:
    position: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]

    def to_dict(self) -> dict[str, list[float]]:
        return {"position": list(self.position), "quaternion_xyzw": list(self.quaternion_xyzw)}

    @classmethod
    def from_dict(cls, d: dict) -> "Pose":
        return cls(tuple(float(v) for v in d["position"]),
                   tuple(float(v) for v in d["quaternion_xyzw"]))


def connect() -> int:
    """A new headless physics client."""
    return p.connect(p.DIRECT)


def reset_world(client: int, table_rgba: tuple[float, float, float, float] = (0.55, 0.45, 0.35, 1.0)
                ) -> int:
    """Empty the world, set fixed physics parameters and add the table; returns its body id.
    Resetting in place (not reconnecting) keeps a worker's client while making every scene
    start from the same state."""
    p.resetSimulation(physicsClientId=client)
    p.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, numSolverIterations=SOLVER_ITERATIONS,
                                numSubSteps=0, deterministicOverlappingPairs=1,
                                physicsClientId=client)
    p.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
    half = list(TABLE_HALF_EXTENTS)
    collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=list(table_rgba),
                                 physicsClientId=client)
    table = p.createMultiBody(0.0, collision, visual, basePosition=[0.0, 0.0, -half[2]],
                              physicsClientId=client)
    p.changeDynamics(table, -1, lateralFriction=TABLE_FRICTION, physicsClientId=client)
    return table


def spawn_object(client: int, spec: ObjectSpec, pose: Pose) -> int:
    """Create the body of ``spec`` with its centre of mass at ``pose``."""
    shapes = create_shapes(client, spec.asset, spec.scale, spec.color_rgba)
    # Maximal coordinates (a plain rigid body) settle faster and jitter less than a one-link
    # multibody.
    body = p.createMultiBody(spec.mass, shapes.collision, shapes.visual,
                             basePosition=list(pose.position),
                             baseOrientation=list(pose.quaternion_xyzw),
                             useMaximalCoordinates=True, physicsClientId=client)
    # Sleeping bodies would not notice a removed supporter, so sleeping is off.
    p.changeDynamics(body, -1, lateralFriction=spec.friction,
                     rollingFriction=spec.rolling_friction, restitution=0.0,
                     frictionAnchor=FRICTION_ANCHOR,
                     activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=client)
    return body


def body_pose(client: int, body: int) -> Pose:
    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
    return Pose(tuple(pos), tuple(quat))


def set_pose(client: int, body: int, pose: Pose) -> None:
    p.resetBasePositionAndOrientation(body, list(pose.position), list(pose.quaternion_xyzw),
                                      physicsClientId=client)
    p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=client)


def bounding_radius(client: int, body: int) -> float:
    """Half the diagonal of the body's bounding box: no point is farther from its centre."""
    lo, hi = p.getAABB(body, physicsClientId=client)
    return float(np.linalg.norm(np.subtract(hi, lo))) / 2


def point_speed(before: Pose, after: Pose, seconds: float, radius: float) -> float:
    """Upper bound of the mean speed, over ``seconds``, of any point of a body of ``radius``:
    linear plus angular speed times radius."""
    shift = float(np.linalg.norm(np.subtract(after.position, before.position)))
    turn = (Rotation.from_quat(after.quaternion_xyzw)
            * Rotation.from_quat(before.quaternion_xyzw).inv()).magnitude()
    return (shift + float(turn) * radius) / seconds


def step(client: int, n: int) -> None:
    for _ in range(n):
        p.stepSimulation(physicsClientId=client)


def settle(client: int, bodies: list[int], max_seconds: float = 4.0, min_seconds: float = 0.1,
           window_steps: int = 12) -> tuple[bool, int]:
    """Step until every body is at rest or ``max_seconds`` of simulated time passed; returns
    (at_rest, steps). At rest: no point of any body moves faster than ``REST_SPEED`` (linear
    speed plus angular speed × the body's radius) on average over a window of ``window_steps``
    steps, on two windows in a row. Averaging ignores the solver's contact jitter on compound
    shapes (instantaneous angular speeds of ~1e-2 rad/s while going nowhere); it still catches
    sliding, tipping and rolling."""
    if not bodies:
        return True, 0
    steps, calm = 0, 0
    max_steps = int(round(max_seconds / TIME_STEP))
    min_steps = int(round(min_seconds / TIME_STEP))
    radii = [bounding_radius(client, b) for b in bodies]
    poses = [body_pose(client, b) for b in bodies]
    while steps < max_steps:
        step(client, window_steps)
        steps += window_steps
        now = [body_pose(client, b) for b in bodies]
        fastest = max(point_speed(a, b, window_steps * TIME_STEP, r)
                      for a, b, r in zip(poses, now, radii))
        calm = calm + 1 if fastest < REST_SPEED else 0
        poses = now
        if calm >= 2 and steps >= min_steps:
            return True, steps
    return False, steps
