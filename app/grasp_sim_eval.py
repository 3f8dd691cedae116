"""``stacklens eval grasps --sim``: simulated top-1 grasp success on isolated objects (seed 003).

For every object of the scenes, the grasp network's top-1 grasp on that object is lifted to a
3D gripper pose (models.grasp_pose) and tried once with the floating Panda hand in the scene's
rebuilt world (sim.grasp_labels.try_grasp, no search over other approaches). Two figures:

- ``sim_success``: the network's top-1 as lifted. The lifted pose's position is the first
  surface the camera sees; the fingers close inside the object, along the line of sight, at
  0.8 of its seen height (:func:`closing_centre`).
- ``sim_success_fitted``: the object's best grasp that the open hand fits around in the depth
  points (models.hand_fit: the closing axis turned and the centre moved as little as needed);
  for an object none of whose grasps fits, the top-1 as lifted (its failures read
  "… (no hand fit: …)").

Where the scenes carry simulated grasp labels, both are also given over the objects with at
least one labelled grasp (``graspable``: the stock hand can hold them at all), and the
rectangle metric is set beside the simulation on those objects (``rectangle_vs_sim``): does the
chosen grasp's rectangle match a label, and does the grasp hold? A miss that holds is a good
grasp the sampled labels do not cover; a match that drops is a rectangle close enough to a
label but not to a grasp that works. This module joins models and sim, which never import
each other.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from annotator import Store
from models.geometric import usable_instance_image
from models.grasp_metrics import matches_any
from models.grasp_pose import GripperPose
from models.grasp_predict import GraspPredictor
from models.hand_fit import FINGERTIP_CLEARANCE_M, HEIGHT_SHARE, HandGeometry

TABLE_Z = 0.0  # sim.world: the table top is the plane z = 0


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


@dataclass
class _Tally:
    """Successes and failure reasons of one way of choosing the grasp."""

    successes: int = 0
    graspable_successes: int = 0
    failures: dict[str, int] = field(default_factory=dict)

    def add(self, success: bool, reason: str, graspable: bool) -> None:
        if success:
            self.successes += 1
            self.graspable_successes += graspable
        else:
            self.failures[reason] = self.failures.get(reason, 0) + 1


@dataclass
class RectangleVsSim:
    """Objects with labelled grasps, counted by whether the chosen grasp's rectangle matches a
    label (the rectangle metric) and whether the same grasp held in the simulated lift."""

    matched_held: int = 0
    matched_dropped: int = 0
    missed_held: int = 0
    missed_dropped: int = 0

    def add(self, matched: bool, held: bool) -> None:
        name = f"{'matched' if matched else 'missed'}_{'held' if held else 'dropped'}"
        setattr(self, name, getattr(self, name) + 1)

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def _share(k: int, n: int) -> float | None:
    return k / n if n else None


def simulate_top1(store: Store, predictor: GraspPredictor, limit: int | None = None,
                  progress: bool = True, hand: HandGeometry = HandGeometry()) -> dict:
    """Metrics ``sim_success`` (share of objects whose top-1 grasp held), ``sim_success_fitted``
    (the best grasp fitted to ``hand``), ``n`` (objects), ``n_scenes``, ``graspable`` (objects
    with a labelled grasp; None when the scenes have no grasp labels) and both successes over
    them, ``rectangle_vs_sim`` (:class:`RectangleVsSim` of the top-1 and of the fitted
    grasp over those objects; None without labels), ``failures`` / ``failures_fitted``
    (reason → count), ``by_category`` (category →
    objects, graspable, top-1 and fitted successes), ``ms_per_object`` (network, hand fit and
    both simulations)."""
    import pybullet as p

    from sim import world
    from sim.grasp_labels import try_grasp

    keys = store.keys()[:limit] if limit else store.keys()
    raw, fitted = _Tally(), _Tally()
    raw_vs_rect, fitted_vs_rect = RectangleVsSim(), RectangleVsSim()
    n = n_scenes = graspable = labelled_scenes = 0
    by_category: dict[str, dict[str, int]] = {}
    total_ms = 0.0
    client = world.connect()
    try:
        for key in tqdm(keys, desc="simulate top-1 grasps", unit="scene", file=sys.stderr,
                        disable=not progress):
            scene, labels = store.load(key)
            if scene.source != "synthetic" or not scene.objects:
                continue  # only generated scenes can be rebuilt in the simulator
            n_scenes += 1
            labelled_scenes += any(o.grasps for o in labels.objects)
            boxes = np.array([o.bbox for o in labels.objects], np.float64).reshape(-1, 4)
            instance_ids = [o.instance for o in labels.objects]
            instances = usable_instance_image(scene, instance_ids)
            rgb = scene.rgb() if predictor.reads_rgb else None
            t = time.perf_counter()
            pred = predictor.predict(rgb, scene.depth_m(), scene.camera, boxes, labels.object_ids,
                                     instances, instance_ids, hand=hand)
            for obj in labels.objects:
                n += 1
                can = bool(obj.grasps)
                graspable += can
                row = by_category.setdefault(obj.category, {"n": 0, "graspable": 0, "top1": 0,
                                                           "fitted": 0})
                row["n"] += 1
                row["graspable"] += can
                top = pred.top1_of(obj.id)
                if top is None or top.pose is None:
                    reason = "not visible" if top is None else "no 3D pose"
                    raw.add(False, reason, can)
                    fitted.add(False, reason, can)
                    continue
                centre = closing_centre(top.pose, scene.camera.T_world_camera[:3, 3])
                result = try_grasp(client, scene, labels, obj.id, centre,
                                   top.pose.closing, top.pose.approach)
                raw.add(result.success, result.reason, can)
                row["top1"] += result.success
                if can:
                    raw_vs_rect.add(matches_any(top.rect, obj.grasps), result.success)
                best = pred.fitted_of(obj.id)
                if best is None:  # nothing fits: the hand goes in as the network said
                    why = top.fit.reason if top.fit is not None else "not fitted"
                    fitted.add(result.success, f"{result.reason} (no hand fit: {why})", can)
                else:
                    pose = best.fit.pose()
                    result = try_grasp(client, scene, labels, obj.id, pose.position,
                                       pose.closing, pose.approach)
                    fitted.add(result.success, result.reason, can)
                if can:
                    fitted_vs_rect.add(matches_any((best or top).rect, obj.grasps),
                                       result.success)
                row["fitted"] += result.success
            total_ms += (time.perf_counter() - t) * 1e3
    finally:
        p.disconnect(physicsClientId=client)
    labelled = labelled_scenes > 0
    return {"arch": predictor.name, "views": predictor.views,
            "sim_success": _share(raw.successes, n),
            "sim_success_fitted": _share(fitted.successes, n),
            "n": n, "n_scenes": n_scenes, "successes": raw.successes,
            "successes_fitted": fitted.successes,
            "graspable": graspable if labelled else None,
            "sim_success_graspable": _share(raw.graspable_successes, graspable) if labelled else None,
            "sim_success_fitted_graspable": (_share(fitted.graspable_successes, graspable)
                                             if labelled else None),
            "rectangle_vs_sim": ({"top1": raw_vs_rect.to_dict(), "fitted": fitted_vs_rect.to_dict()}
                                 if labelled else None),
            "failures": dict(sorted(raw.failures.items())),
            "failures_fitted": dict(sorted(fitted.failures.items())),
            "by_category": dict(sorted(by_category.items())),
            "ms_per_object": total_ms / n if n else None}
