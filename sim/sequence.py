"""A scene's pick sequence: which order (labelled, random, reverse, or one passed in such as a
model's prediction) and which grasps (analytic on the object's points, lifted from the labels,
or 3D poses passed in), then one ``ArmRun`` over the scene's world.
"""
from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from annotator import Labels, RelationGraph, Scene

from .arm import ArmConfig, ArmRun
from .grasp_poses import GraspPose, lift_rectangle, top_grasp_candidates
from .scene_world import SceneWorld, build_world

ORDERS = ("labels", "predicted", "random", "reverse")
GRASP_SOURCES = ("analytic", "labels", "predicted")


def labelled_order(labels: Labels) -> list[int]:
    """The safe order of the labelled relation graph (leaves first, ties by id)."""
    return RelationGraph.from_labels(labels).manipulation_order()


def random_order(labels: Labels, seed: int, scene_id: str) -> list[int]:
    """A random order, the same for a given seed and scene (whatever else runs)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(scene_id.encode())]))
    ids = labels.object_ids
    return [ids[k] for k in rng.permutation(len(ids))]


def order_for(source: str, labels: Labels, seed: int = 0, scene_id: str = "") -> list[int]:
    """The order named ``source`` (``predicted`` orders come from the caller)."""
    if source == "labels":
        return labelled_order(labels)
    if source == "reverse":
        return labelled_order(labels)[::-1]
    if source == "random":
        return random_order(labels, seed, scene_id)
    raise ValueError(f"order must be one of labels, random, reverse (or a list of object ids "
                     f"such as a model's prediction), got {source!r}")


def analytic_plan(scene_world: SceneWorld, object_id: int, max_opening: float
                  ) -> list[GraspPose]:
    """Analytic top grasps on the object's surface where the object is *now*, best first
    (the arm rehearses them in this order and takes the first that holds)."""
    return top_grasp_candidates(scene_world.surface_samples(object_id), max_opening)


def labelled_grasps(scene: Scene, labels: Labels, max_opening: float) -> dict[int, GraspPose]:
    """Each object's first labelled grasp lifted to 3D (objects without one are left out)."""
    out: dict[int, GraspPose] = {}
    with_grasps = [o for o in labels.objects if o.grasps]
    if not with_grasps:
        return out
    depth = scene.depth_m()
    instances = scene.instances()
    for obj in with_grasps:
        mask = instances == obj.instance if instances is not None and obj.instance else None
        for g in obj.grasps:
            pose = lift_rectangle(g, depth, scene.camera, max_opening, mask)
            if pose is not None:
                out[obj.id] = pose
                break
    return out


@dataclass(frozen=True)
class Plan:
    """What a run needs besides the world: the order and the fixed grasps."""

    order: list[int]
    grasps: dict[int, GraspPose]  # objects not here get an analytic grasp when picked
    grasp_source: str
    # closed loop: asked for the next object before each pick (``ArmRun``'s ``choose``);
    # ``order`` is then ignored
    choose: Callable[[ArmRun], int | None] | None = None


def make_plan(scene: Scene, labels: Labels, order: str | Sequence[int] | Callable,
              grasp_source: str,
              seed: int = 0, predicted_grasps: Mapping[int, GraspPose] | None = None,
              config: ArmConfig = ArmConfig()) -> Plan:
    """``order``: a name of ``ORDERS`` but "predicted", the object ids, or a function that
    chooses each next object when the arm is ready for it (a closed loop, see ``ArmRun``)."""
    choose = order if callable(order) else None
    if choose is not None:
        ids: list[int] = []
    else:
        ids = order_for(order, labels, seed, scene.id) if isinstance(order, str) else list(order)
    if grasp_source == "analytic":
        grasps: dict[int, GraspPose] = {}
    elif grasp_source == "labels":
        grasps = labelled_grasps(scene, labels, 2 * config.stroke_m)
    elif grasp_source == "predicted":
        if predicted_grasps is None:
            raise ValueError("grasp source 'predicted' needs the caller's 3D grasp poses")
        grasps = dict(predicted_grasps)
    else:
        raise ValueError(f"grasp source must be one of {', '.join(GRASP_SOURCES)}, "
                         f"got {grasp_source!r}")
    return Plan(ids, grasps, grasp_source, choose)


def start_run(client: int, scene: Scene, labels: Labels, plan: Plan,
              config: ArmConfig = ArmConfig()) -> ArmRun:
    """Build the scene's world on ``client`` and an arm run over it (not started)."""
    scene_world = build_world(client, scene, labels)
    opening = 2 * config.stroke_m
    return ArmRun(scene_world, plan.order, plan.grasps, config,
                  plan=lambda w, i: analytic_plan(w, i, opening), choose=plan.choose)
