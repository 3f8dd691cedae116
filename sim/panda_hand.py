"""A floating Franka Panda hand: the hand and its two fingers, moved by a constraint.

Built from the meshes of ``pybullet_data/franka_panda`` (the arm is left out). Hand frame as in
the Panda URDF: z is the approach direction (from the wrist towards the fingertips), y the
closing axis (the left finger opens along +y, the right along −y), x across the finger pads.
PyBullet ignores the URDF's ``<mimic>``, so both finger joints are driven with the same target.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from annotator.atomic import write_bytes_atomic

from .mesh_cache import cache_dir

MAX_OPENING_M = 0.08  # both fingers at their 0.04 m limit
FINGER_FORCE_N = 20.0  # the URDF's finger effort limit
FINGER_SPEED = 0.3  # m/s per finger (the URDF says 0.2; faster closing saves simulated time)
FINGER_BASE_Z = 0.0584  # finger joints' origin in the hand frame
FINGERTIP_Z = 0.1122  # tip of the finger pads (finger mesh reaches 0.0538 past the joints)
PAD_WIDTH_M = 0.021  # finger pad extent along the hand's x axis
HAND_FORCE_N = 500.0  # strength of the constraint that carries the hand
PARKED = (0.0, 0.0, 5.0)  # where the hand waits between trials, far above the table

# The base link's inertial origin is the hand frame: PyBullet poses a base by its centre of mass.
_URDF = """<?xml version="1.0"?>
<robot name="panda_hand">
  <link name="panda_hand">
    <inertial><origin xyz="0 0 0"/><mass value="0.81"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0025" iyz="0" izz="0.0017"/></inertial>
    <collision><geometry><mesh filename="{data}/franka_panda/meshes/collision/hand.obj"/></geometry></collision>
    <visual><geometry><mesh filename="{data}/franka_panda/meshes/collision/hand.obj"/></geometry></visual>
  </link>
  <link name="panda_leftfinger">
    <contact><friction_anchor/><stiffness value="30000.0"/><damping value="1000.0"/>
      <spinning_friction value="0.1"/><lateral_friction value="1.0"/></contact>
    <inertial><origin xyz="0 0.01 0.02"/><mass value="0.1"/>
      <inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="1e-5"/></inertial>
    <collision><geometry><mesh filename="{data}/franka_panda/meshes/collision/finger.obj"/></geometry></collision>
    <visual><geometry><mesh filename="{data}/franka_panda/meshes/collision/finger.obj"/></geometry></visual>
  </link>
  <link name="panda_rightfinger">
    <contact><friction_anchor/><stiffness value="30000.0"/><damping value="1000.0"/>
      <spinning_friction value="0.1"/><lateral_friction value="1.0"/></contact>
    <inertial><origin xyz="0 -0.01 0.02"/><mass value="0.1"/>
      <inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="1e-5"/></inertial>
    <collision><origin rpy="0 0 3.14159265359"/><geometry><mesh filename="{data}/franka_panda/meshes/collision/finger.obj"/></geometry></collision>
    <visual><origin rpy="0 0 3.14159265359"/><geometry><mesh filename="{data}/franka_panda/meshes/collision/finger.obj"/></geometry></visual>
  </link>
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/><child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584"/><axis xyz="0 1 0"/>
    <limit effort="20" lower="0.0" upper="0.04" velocity="0.2"/>
  </joint>
  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/><child link="panda_rightfinger"/>
    <origin xyz="0 0 0.0584"/><axis xyz="0 -1 0"/>
    <limit effort="20" lower="0.0" upper="0.04" velocity="0.2"/>
  </joint>
</robot>
"""
FINGERS = (0, 1)  # joint (= link) indices of the left and right finger


def hand_urdf() -> Path:
    """The hand's URDF in the asset cache, pointing at this install's pybullet_data meshes."""
    text = _URDF.format(data=Path(pybullet_data.getDataPath()).as_posix())
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = cache_dir() / f"panda_hand-{digest}.urdf"
    if not path.exists():
        write_bytes_atomic(path, text.encode())
    return path


@dataclass(frozen=True)
class Hand:
    body: int
    constraint: int
    client: int

    def place(self, position: np.ndarray, quaternion_xyzw: np.ndarray, opening: float) -> None:
        """Teleport the hand (at rest) with the fingers at ``opening`` and hold it there."""
        p.resetBasePositionAndOrientation(self.body, list(position), list(quaternion_xyzw),
                                          physicsClientId=self.client)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for j in FINGERS:
            p.resetJointState(self.body, j, opening / 2, 0.0, physicsClientId=self.client)
        self.move(position, quaternion_xyzw)
        self.drive_fingers(opening)

    def move(self, position: np.ndarray, quaternion_xyzw: np.ndarray) -> None:
        """Pull the hand towards this pose (the constraint's target)."""
        p.changeConstraint(self.constraint, jointChildPivot=list(position),
                           jointChildFrameOrientation=list(quaternion_xyzw),
                           maxForce=HAND_FORCE_N, physicsClientId=self.client)

    def drive_fingers(self, opening: float, force: float = FINGER_FORCE_N) -> None:
        for j in FINGERS:
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=opening / 2,
                                    force=force, maxVelocity=FINGER_SPEED,
                                    physicsClientId=self.client)

    def opening(self) -> float:
        return float(sum(p.getJointState(self.body, j, physicsClientId=self.client)[0]
                         for j in FINGERS))

    def park(self) -> None:
        self.place(np.array(PARKED), np.array([0.0, 0.0, 0.0, 1.0]), MAX_OPENING_M)


def load_hand(client: int) -> Hand:
    """Add a floating hand to the world, parked far above the table, fingers open."""
    body = p.loadURDF(str(hand_urdf()), PARKED, [0, 0, 0, 1], useFixedBase=False,
                      flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
    constraint = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                    list(PARKED), physicsClientId=client)
    hand = Hand(body, constraint, client)
    for j in FINGERS:
        p.changeDynamics(body, j, lateralFriction=1.0, physicsClientId=client)
    hand.park()
    return hand
