"""Support relations on hand-built stacks (REGRAD's removal criterion)."""
from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from sim import world
from sim.catalog import ObjectSpec
from sim.physics_labels import break_cycles, support_relations, touching_pairs
from sim.moves import lean_pose
from sim.world import Pose

UP = (0.0, 0.0, 0.0, 1.0)


def _box(x: float, y: float, z: float, mass: float = 0.2) -> ObjectSpec:
    asset = {"kind": "procedural", "shape": "box", "params": {"x": x, "y": y, "z": z}}
    return ObjectSpec("box", "test", asset, 1.0, (0.5, 0.5, 0.5, 1.0), mass)


@pytest.fixture
def client():
    c = world.connect()
    world.reset_world(c)
    yield c
    p.disconnect(c)


def _build(client: int, items: list[tuple[ObjectSpec, Pose]]) -> list[int]:
    bodies = [world.spawn_object(client, spec, pose) for spec, pose in items]
    at_rest, _ = world.settle(client, bodies)
    assert at_rest
    return bodies


def test_chain_of_three_boxes(client):
    b = _box(0.1, 0.1, 0.05)
    one, two, three = _build(client, [(b, Pose((0, 0, 0.025), UP)), (b, Pose((0, 0, 0.078), UP)),
                                      (b, Pose((0, 0, 0.131), UP))])
    # Direct relations only: the top box rests on the middle one, not on the bottom one.
    assert support_relations(client, [one, two, three]) == sorted([(two, one), (three, two)])


def test_plate_on_two_boxes_has_two_parents(client):
    b = _box(0.08, 0.08, 0.06)
    left, right, plate = _build(client, [(b, Pose((-0.09, 0, 0.03), UP)),
                                         (b, Pose((0.09, 0, 0.03), UP)),
                                         (_box(0.3, 0.1, 0.015, 0.1), Pose((0, 0, 0.0685), UP))])
    relations = support_relations(client, [left, right, plate])
    assert relations == sorted([(plate, left), (plate, right)])


def test_touching_side_by_side_is_no_relation(client):
    b = _box(0.1, 0.1, 0.05)
    a, c = _build(client, [(b, Pose((-0.0505, 0, 0.025), UP)), (b, Pose((0.0505, 0, 0.025), UP))])
    assert touching_pairs(client, [a, c]) == [(a, c)]
    assert support_relations(client, [a, c]) == []


def test_plank_leaning_on_a_box(client):
    height, length, thick = 0.1, 0.25, 0.012
    edge = np.array([-0.05, 0.0, height])
    plank_pose = lean_pose(edge, np.array([-1.0, 0.0]), length, thick, u=0.8)
    box, plank = _build(client, [(_box(0.1, 0.1, height, 0.3), Pose((0, 0, height / 2), UP)),
                                 (_box(length, 0.05, thick, 0.05), plank_pose)])
    tilt = math.degrees(math.acos(np.clip(
        p.getMatrixFromQuaternion(world.body_pose(client, plank).quaternion_xyzw)[8], -1, 1)))
    assert tilt > 15.0  # still leaning, not lying flat
    assert support_relations(client, [box, plank]) == [(plank, box)]


def test_labelling_leaves_the_world_exactly_as_it_was(client):
    b = _box(0.1, 0.1, 0.05)
    bodies = _build(client, [(b, Pose((0, 0, 0.025), UP)), (b, Pose((0.01, 0, 0.078), UP))])
    before = [world.body_pose(client, x) for x in bodies]
    support_relations(client, bodies)
    assert [world.body_pose(client, x) for x in bodies] == before


def test_break_cycles_keeps_the_higher_object_on_the_lower():
    heights = {1: 0.05, 2: 0.08, 3: 0.2}
    kept, dropped = break_cycles([(1, 2), (2, 1), (3, 2)], heights)
    assert dropped == [(1, 2)]  # 1 is lower than 2: "1 rests on 2" goes
    assert kept == [(2, 1), (3, 2)]
    kept, dropped = break_cycles([(1, 2), (2, 3), (3, 1)], heights)
    assert dropped == [(2, 3)]  # the child lowest under its parent
    assert kept == [(1, 2), (3, 1)]
