"""The Franka Panda from ``pybullet_data``: loading, inverse kinematics to the grasp target
(link 11, ``panda_grasptarget``), reach checks and motor commands.

PyBullet ignores the URDF's ``<mimic>`` tag, so the two fingers are coupled with a gear
constraint (ratio −1) and both are driven. The stock fingers open 8 cm; most boxes and every
book of the catalog are wider than that, so the preview uses a *long-stroke* copy of the URDF
whose finger travel is ``stroke_m`` per finger (the copy is written once into the asset cache,
with absolute mesh paths). ``stroke_m=0.04`` is the stock hand.
"""
from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from .mesh_cache import cache_dir

PANDA_DIR = Path(pybullet_data.getDataPath()) / "franka_panda"
STOCK_STROKE_M = 0.04
LONG_STROKE_M = 0.15  # per finger: opens 30 cm, enough for the catalog's books, trays, plates
ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
GRASP_LINK = 11  # panda_grasptarget: between the fingertips, 10.5 cm below the hand
HOME = (0.0, -0.6, 0.0, -2.4, 0.0, 1.9, math.pi / 4)  # hand above the table, pointing down
ARM_FORCE = 240.0
FINGER_FORCE = 60.0  # the firmest squeeze: books of ~0.9 kg slipped out at 30 N
MIN_FINGER_FORCE = 30.0
GRIP_SAFETY = 20.0  # squeeze per newton of the held object's weight (friction 1.2, two fingers:
# about three times what holding it against gravity and the carry's acceleration takes)
FINGER_SPEED = 0.25  # m/s per finger while closing (the URDF says 0.2)
FINGER_FRICTION = 1.2
FINGER_SPINNING_FRICTION = 0.05
REACH_TOLERANCE_M = 0.01
REACH_TOLERANCE_RAD = math.radians(8.0)


def panda_urdf(stroke_m: float = LONG_STROKE_M) -> Path:
    """Path of the Panda URDF with ``stroke_m`` finger travel (the stock file for 0.04)."""
    stock = PANDA_DIR / "panda.urdf"
    if abs(stroke_m - STOCK_STROKE_M) < 1e-9:
        return stock
    path = cache_dir() / f"panda-stroke-{stroke_m:.3f}.urdf"
    if path.exists():
        return path
    text = stock.read_text()
    text = text.replace("package://", f"{PANDA_DIR}/")
    text = re.sub(r'(<limit effort="20" lower="0.0" upper=")0.04(")', rf"\g<1>{stroke_m}\g<2>",
                  text)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)  # atomic: parallel workers write identical bytes
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def down_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Hand pointing straight down, fingers closing along the world direction ``yaw``
    (the hand's y axis is the closing axis; Rx(π) flips it, hence the quarter turn)."""
    return tuple(p.getQuaternionFromEuler((math.pi, 0.0, yaw - math.pi / 2)))


@dataclass(frozen=True)
class Reach:
    """An IK solution and how far its forward kinematics lands from the asked pose."""

    q: tuple[float, ...]
    position_error_m: float
    angle_error_rad: float
    yaw: float = 0.0  # the closing direction reached (the asked one, or it plus a half turn)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the asked grasp-target position

    @property
    def ok(self) -> bool:
        return (self.position_error_m <= REACH_TOLERANCE_M
                and self.angle_error_rad <= REACH_TOLERANCE_RAD)


class Panda:
    def __init__(self, client: int, base_position: tuple[float, float, float],
                 stroke_m: float = LONG_STROKE_M) -> None:
        self.client = client
        self.stroke_m = stroke_m
        self.finger_force = FINGER_FORCE
        self.body = p.loadURDF(str(panda_urdf(stroke_m)), basePosition=list(base_position),
                               useFixedBase=True, flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
                               physicsClientId=client)
        info = [p.getJointInfo(self.body, j, physicsClientId=client)
                for j in range(p.getNumJoints(self.body, physicsClientId=client))]
        self.joint_names = {j: row[1].decode() for j, row in enumerate(info)}
        self.lower = [info[j][8] for j in ARM_JOINTS]
        self.upper = [info[j][9] for j in ARM_JOINTS]
        self.max_velocity = [info[j][11] for j in ARM_JOINTS]  # rad/s, from the URDF
        gear = p.createConstraint(self.body, FINGER_JOINTS[0], self.body, FINGER_JOINTS[1],
                                  p.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0],
                                  physicsClientId=client)
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=100, physicsClientId=client)
        for j in FINGER_JOINTS:
            # The URDF's friction anchor makes released objects stick to a finger.
            # Spinning friction resists a held object pivoting about the closing axis.
            p.changeDynamics(self.body, j, lateralFriction=FINGER_FRICTION,
                             spinningFriction=FINGER_SPINNING_FRICTION,
                             frictionAnchor=0, contactStiffness=3e5, contactDamping=3e3,
                             physicsClientId=client)
        self.reset(HOME, opening=2 * stroke_m)

    # -- state ---------------------------------------------------------------------------------
    def reset(self, q: tuple[float, ...], opening: float) -> None:
        """Teleport the joints (no physics) and hold them there."""
        for j, v in zip(ARM_JOINTS, q):
            p.resetJointState(self.body, j, v, 0.0, physicsClientId=self.client)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body, j, opening / 2, 0.0, physicsClientId=self.client)
        self.command(q, opening)

    def arm_q(self) -> tuple[float, ...]:
        return tuple(s[0] for s in p.getJointStates(self.body, ARM_JOINTS,
                                                    physicsClientId=self.client))

    def opening(self) -> float:
        """Distance between the fingers (m)."""
        return float(sum(s[0] for s in p.getJointStates(self.body, FINGER_JOINTS,
                                                        physicsClientId=self.client)))

    def named_q(self) -> dict[str, float]:
        """Positions of the 7 arm joints and both fingers, by URDF joint name."""
        joints = ARM_JOINTS + FINGER_JOINTS
        states = p.getJointStates(self.body, joints, physicsClientId=self.client)
        return {self.joint_names[j]: float(s[0]) for j, s in zip(joints, states)}

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        state = p.getLinkState(self.body, GRASP_LINK, computeForwardKinematics=True,
                               physicsClientId=self.client)
        return np.asarray(state[4]), np.asarray(state[5])

    def set_finger_friction(self, friction: float) -> None:
        for j in FINGER_JOINTS:
            p.changeDynamics(self.body, j, lateralFriction=friction, physicsClientId=self.client)

    def finger_contacts(self, body: int) -> int:
        """How many fingers touch ``body``."""
        return sum(bool(p.getContactPoints(self.body, body, linkIndexA=j,
                                           physicsClientId=self.client))
                   for j in FINGER_JOINTS)

    # -- kinematics ----------------------------------------------------------------------------
    def ik(self, position: np.ndarray, yaw: float, seed: tuple[float, ...] | None = None
           ) -> tuple[float, ...]:
        """Arm joint angles putting the grasp target at ``position``, pointing down."""
        rest = list(seed or HOME)
        ranges = [u - lo for lo, u in zip(self.lower, self.upper)]
        q = p.calculateInverseKinematics(
            self.body, GRASP_LINK, list(map(float, position)), list(down_quaternion(yaw)),
            lowerLimits=self.lower + [0.0] * 4, upperLimits=self.upper + [self.stroke_m] * 4,
            jointRanges=ranges + [self.stroke_m] * 4, restPoses=rest + [0.0] * 4,
            maxNumIterations=200, residualThreshold=1e-5, physicsClientId=self.client)
        return tuple(float(np.clip(v, lo, u)) for v, lo, u in zip(q[:7], self.lower, self.upper))

    def reach(self, position: np.ndarray, yaw: float, seed: tuple[float, ...] | None = None
              ) -> Reach:
        """IK for the pose from the current joints and from ``HOME`` (the better of the two),
        checked by forward kinematics. The world is left as it was."""
        tries = [self._reach_from(position, yaw, seed)]
        if not tries[0].ok:
            tries.append(self._reach_from(position, yaw, HOME))
        return min(tries, key=lambda r: (not r.ok, r.position_error_m + 0.05 * r.angle_error_rad))

    def _reach_from(self, position: np.ndarray, yaw: float, seed: tuple[float, ...] | None
                    ) -> Reach:
        state = p.saveState(physicsClientId=self.client)
        try:
            if seed is not None:
                for j, v in zip(ARM_JOINTS, seed):
                    p.resetJointState(self.body, j, v, physicsClientId=self.client)
            q = self.ik(position, yaw, seed)
            for _ in range(3):  # IK from a nearby start converges better: refine twice
                for j, v in zip(ARM_JOINTS, q):
                    p.resetJointState(self.body, j, v, physicsClientId=self.client)
                q = self.ik(position, yaw, q)
            for j, v in zip(ARM_JOINTS, q):
                p.resetJointState(self.body, j, v, physicsClientId=self.client)
            got, quat = self.grasp_pose()
        finally:
            p.restoreState(state, physicsClientId=self.client)
            p.removeState(state, physicsClientId=self.client)
        want = np.asarray(p.getMatrixFromQuaternion(down_quaternion(yaw))).reshape(3, 3)
        have = np.asarray(p.getMatrixFromQuaternion(list(quat))).reshape(3, 3)
        # angle of the approach axis plus the closing axis (a half turn about z is the same grasp)
        approach = math.acos(float(np.clip(want[:, 2] @ have[:, 2], -1, 1)))
        closing = math.acos(float(np.clip(abs(want[:, 1] @ have[:, 1]), 0, 1)))
        return Reach(q, float(np.linalg.norm(got - np.asarray(position))), max(approach, closing),
                     yaw, tuple(float(v) for v in position))

    def best_reach(self, position: np.ndarray, yaw: float, seed: tuple[float, ...] | None = None
                   ) -> Reach:
        """``reach`` for the grasp closing along ``yaw`` or along ``yaw ± π`` (the same grasp
        with the hand turned round; the wrist's joint range often allows only one)."""
        base = math.remainder(yaw, math.pi)  # in [-π/2, π/2]
        tries = [self.reach(position, base + k * math.pi, seed) for k in (0, 1, -1)]
        return min(tries, key=lambda r: (not r.ok, r.position_error_m + 0.05 * r.angle_error_rad))

    # -- motors --------------------------------------------------------------------------------
    def grip_for(self, mass_kg: float) -> None:
        """Squeeze just firmly enough for an object of ``mass_kg``: the full force squirts a
        light object out of the soft finger contacts."""
        self.finger_force = float(np.clip(GRIP_SAFETY * 9.81 * mass_kg, MIN_FINGER_FORCE,
                                          FINGER_FORCE))

    def command(self, q: tuple[float, ...], opening: float, finger_force: float | None = None
                ) -> None:
        p.setJointMotorControlArray(self.body, list(ARM_JOINTS), p.POSITION_CONTROL,
                                    targetPositions=list(q), forces=[ARM_FORCE] * 7,
                                    positionGains=[0.3] * 7, physicsClientId=self.client)
        self.command_fingers(opening, finger_force)

    def command_fingers(self, opening: float, force: float | None = None,
                        max_speed: float | None = None) -> None:
        """Drive both fingers to ``opening``; ``max_speed`` (m/s per finger) opens gently."""
        half = float(np.clip(opening / 2, 0.0, self.stroke_m))
        force = self.finger_force if force is None else force
        for j in FINGER_JOINTS:
            kwargs = {"maxVelocity": FINGER_SPEED if max_speed is None else max_speed}
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=half,
                                    force=force, physicsClientId=self.client, **kwargs)
