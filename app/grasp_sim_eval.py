"""``stacklens eval grasps --sim``: simulated top-1 grasp success on isolated objects (seed 003).

For every object of the scenes, the grasp network's top-1 grasp on that object is lifted to a
3D gripper pose (models.grasp_pose) and tried once with the floating Panda hand in the scene's
rebuilt world (sim.grasp_labels.try_grasp, no search over other approaches). The lifted pose's
position is the first surface the camera sees; the fingers close inside the object, along the line of
sight, at 0.8 of its seen height (:func:`closing_centre`). This module joins models and sim,
which never import each other.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from tqdm import tqdm

from annotator import Store
from models.geometric import usable_instance_image
from models.grasp_pose import GripperPose
from models.grasp_predict import GraspPredictor

TABLE_Z = 0.0  # sim.world: the table top is the plane z = 0
HEIGHT_SHARE = 0.8  # of the seen height above the table, where the pads close (chosen on the
# sample scenes' lifted label rectangles: 0.5 → 9, 0.7 → 16, 0.8 → 21, 1.0 → 19 of 57 held)
FINGERTIP_CLEARANCE_M = 0.02  # lowest pad centre: the pads reach ~1.2 cm beyond it (sim.panda_hand)


def closing_centre(pose: GripperPose, camera_origin: np.ndarray,
                   height_share: float | None = None, clearance_m: float | None = None
                   ) -> np.ndarray:
    """Where the pads close. The lifted position is the first surface the camera ray through
    the rectangle's centre meets; the grasp's centre (between the contacts) lies farther along
    that ray, inside the object. For an object resting on the table take the ray's point at
    :data:`HEIGHT_SHARE` of the seen height, but high enough that the fingertips stay clear of
    the table (:data:`FINGERTIP_CLEARANCE_M`)."""
    position = np.asarray(pose.position, float)
    ray = position - np.asarray(camera_origin, float)
    ray /= np.linalg.norm(ray)
    height = float(position[2]) - TABLE_Z
    share = HEIGHT_SHARE if height_share is None else height_share
    clearance = FINGERTIP_CLEARANCE_M if clearance_m is None else clearance_m
    target = max(share * height, clearance)
    if ray[2] >= -1e-6 or height <= target:  # a ray that does not descend, or a thin object
        return position
    return position + (height - target) / -ray[2] * ray


def simulate_top1(store: Store, predictor: GraspPredictor, limit: int | None = None,
                  progress: bool = True) -> dict:
    """Metrics ``sim_success`` (share of objects whose top-1 grasp held), ``n`` (objects),
    ``n_scenes``, ``failures`` (reason → count), ``ms_per_object`` (network + simulation)."""
    import pybullet as p

    from sim import world
    from sim.grasp_labels import try_grasp

    keys = store.keys()[:limit] if limit else store.keys()
    successes = n = n_scenes = 0
    failures: dict[str, int] = {}
    total_ms = 0.0
    client = world.connect()
    try:
        for key in tqdm(keys, desc="simulate top-1 grasps", unit="scene", file=sys.stderr,
                        disable=not progress):
            scene, labels = store.load(key)
            if scene.source != "synthetic" or not scene.objects:
                continue  # only generated scenes can be rebuilt in the simulator
            n_scenes += 1
            boxes = np.array([o.bbox for o in labels.objects], np.float64).reshape(-1, 4)
            instance_ids = [o.instance for o in labels.objects]
            instances = usable_instance_image(scene, instance_ids)
            rgb = scene.rgb() if predictor.config.input == "rgbd" else None
            t = time.perf_counter()
            pred = predictor.predict(rgb, scene.depth_m(), scene.camera, boxes, labels.object_ids,
                                     instances, instance_ids)
            for oid in labels.object_ids:
                n += 1
                top = pred.top1_of(oid)
                if top is None or top.pose is None:
                    reason = "not visible" if top is None else "no 3D pose"
                    failures[reason] = failures.get(reason, 0) + 1
                    continue
                centre = closing_centre(top.pose, scene.camera.T_world_camera[:3, 3])
                result = try_grasp(client, scene, labels, oid, centre,
                                   top.pose.closing, top.pose.approach)
                if result.success:
                    successes += 1
                else:
                    failures[result.reason] = failures.get(result.reason, 0) + 1
            total_ms += (time.perf_counter() - t) * 1e3
    finally:
        p.disconnect(physicsClientId=client)
    return {"arch": predictor.config.arch, "sim_success": successes / n if n else None,
            "n": n, "n_scenes": n_scenes, "successes": successes,
            "failures": dict(sorted(failures.items())),
            "ms_per_object": total_ms / n if n else None}
