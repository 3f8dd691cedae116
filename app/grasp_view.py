"""What the grasp layers of the "3D shape" folder draw: grasp rectangles on the RGB image and a
small two-finger gripper (line segments) at the 3D pose of each object's top grasps, from the
labels (simulated grasps) or from a grasp network (models.grasp_predict). Plain arrays only;
the viser side is app.shape_layers.

Label grasps with finger contacts get their pose from the contacts (the true 3D grasp: centre
between the pads, closing along them, the stored approach); others are lifted from the image
rectangle and the depth like a network's grasp (models.grasp_pose.lift_grasp).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from annotator import Camera, Grasp, Labels
from annotator.formats.grasp_rect import grasp_to_corners
from models.grasp_pose import GraspLiftError, GripperPose, lift_grasp, roll_of

from .palette import object_color

TOP_GRASPS = 3  # per object
ALL = 0  # object selection: every object
FINGER_M = 0.04  # drawn finger length
STEM_M = 0.04  # drawn wrist stem above the palm
CLEARANCE_M = 0.01  # each side of the contacts (as the labels' rectangles: sim.grasp_labels)


@dataclass(frozen=True)
class GraspView:
    object_id: int
    rank: int  # 0 = the object's best grasp
    rect: Grasp  # image pixels
    quality: float | None  # network quality; None for labels
    pose: GripperPose | None  # None when it cannot be lifted to 3D
    fit_note: str = ""  # network grasps: how the hand fit changed the grasp, or why it fails


def contact_pose(g: Grasp, camera: Camera) -> GripperPose | None:
    """The 3D grasp of a simulated label from its finger contacts, or None without them."""
    if g.contacts is None:
        return None
    c0, c1 = (np.asarray(c, float) for c in g.contacts)
    approach = np.asarray(g.approach if g.approach is not None else (0.0, 0.0, -1.0), float)
    approach = approach / np.linalg.norm(approach)
    closing = (c1 - c0) - np.dot(c1 - c0, approach) * approach  # ⟂ approach
    span = float(np.linalg.norm(closing))
    if span < 1e-9:
        return None
    closing = closing / span
    return GripperPose((c0 + c1) / 2, approach, closing, roll_of(closing, "table", camera),
                       span + 2 * CLEARANCE_M, 0.0)


def label_grasp_views(labels: Labels, depth_m: np.ndarray, camera: Camera,
                      top: int = TOP_GRASPS) -> tuple[GraspView, ...]:
    """The first ``top`` labelled grasps of every object, with their 3D poses."""
    out = []
    for obj in labels.objects:
        for rank, g in enumerate(obj.grasps[:top]):
            pose = contact_pose(g, camera)
            if pose is None:
                try:
                    pose = lift_grasp(g, depth_m, camera)
                except GraspLiftError:
                    pose = None
            out.append(GraspView(obj.id, rank, g, None, pose))
    return tuple(out)


def predicted_grasp_views(per_object: dict, top: int = TOP_GRASPS) -> tuple[GraspView, ...]:
    """``GraspPrediction.per_object`` (object id → [PredictedGrasp], best first) as views. A
    grasp fitted to the hand (``PredictedGrasp.fit``, models.hand_fit) is drawn where the hand
    would close: turned and centred on the object, at the pads' height."""
    out = []
    for oid, gs in per_object.items():
        for rank, g in enumerate(gs[:top]):
            fitted = g.fit.pose(CLEARANCE_M) if g.fit is not None else None
            note = g.fit.summary() if g.fit is not None else ""
            out.append(GraspView(oid, rank, g.rect, float(g.quality), fitted or g.pose, note))
    return tuple(out)


def _chosen(views: tuple[GraspView, ...], object_id: int, top: int) -> list[GraspView]:
    return [v for v in views if (object_id == ALL or v.object_id == object_id) and v.rank < top]


def draw_grasp_rectangles(rgb: np.ndarray, views: tuple[GraspView, ...], object_id: int = ALL,
                          top: int = TOP_GRASPS) -> np.ndarray:
    """Copy of ``rgb`` with each chosen grasp's rectangle in its object's colour: the jaws
    (the ``h`` sides, where the fingers are) thick, the opening sides thin; the best grasp of
    each object drawn last and thickest."""
    out = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    scale = max(out.shape[:2]) / 640.0
    for v in sorted(_chosen(views, object_id, top), key=lambda v: -v.rank):
        p = np.round(grasp_to_corners(v.rect)).astype(np.int32)
        color = object_color(v.object_id)
        thin = max(1, round((2 if v.rank == 0 else 1) * scale))
        cv2.polylines(out, [p], True, color, thin, cv2.LINE_AA)
        for a, b in ((1, 2), (3, 0)):  # p2 → p3 and p4 → p1 run along h: the finger pads
            cv2.line(out, tuple(p[a]), tuple(p[b]), color, 2 * thin + 1, cv2.LINE_AA)
    return out


def gripper_segments(pose: GripperPose) -> np.ndarray:
    """(5, 2, 3) line segments of a two-finger gripper at ``pose``: two fingers whose tips are
    the pads at ``position ± closing · opening / 2``, the palm joining their bases, and a
    wrist stem behind the palm (against the approach)."""
    c, a, x = (np.asarray(v, float) for v in (pose.position, pose.approach, pose.closing))
    half = 0.5 * max(pose.opening_m, 0.0) * x
    tips = (c - half, c + half)
    bases = tuple(t - FINGER_M * a for t in tips)
    palm_mid = c - FINGER_M * a
    return np.array([[tips[0], bases[0]], [tips[1], bases[1]], [bases[0], palm_mid],
                     [palm_mid, bases[1]], [palm_mid, palm_mid - STEM_M * a]], np.float32)


def gripper_lines(views: tuple[GraspView, ...], object_id: int = ALL, top: int = TOP_GRASPS
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(segments (N, 2, 3), colours (N, 2, 3) uint8) of the grippers of the chosen grasps with
    a 3D pose; the best grasp in the object's colour, the others paler."""
    segs, colors = [], []
    for v in _chosen(views, object_id, top):
        if v.pose is None:
            continue
        s = gripper_segments(v.pose)
        color = np.array(object_color(v.object_id), float)
        if v.rank > 0:
            color = 0.5 * color + 0.5 * 255
        segs.append(s)
        colors.append(np.tile(np.round(color).astype(np.uint8), (len(s), 2, 1)))
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segs), np.concatenate(colors)
