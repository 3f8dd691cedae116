"""Top-down grasp poses for the arm: where the grasp target goes, the closing direction and
the opening — from an object's 3D points (analytic), from a labelled image rectangle lifted
with depth and the camera, or passed in by a caller (predicted grasps).

All functions here are pure (arrays in, a GraspPose out): no physics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from annotator import Camera, Grasp, gravity_aligned_box

FINGER_CLEARANCE_M = 0.03  # opening beyond the object's width, so the fingers go down free
FINGER_DEPTH_M = 0.03  # how far below the top the grasp target goes (fingertips ~7 mm lower)
RIM_DEPTH_M = 0.015
FLOOR_CLEARANCE_M = 0.012  # the grasp target stays this far above the object's lowest point
RIM_INSET_M = 0.012  # a rim grasp closes on the outermost 1.2 cm of the object


@dataclass(frozen=True)
class GraspPose:
    """A top-down grasp: the grasp target (between the fingertips, world metres), the world
    direction the fingers close along (radians about z; θ and θ + π are the same grasp) and
    the opening to approach with."""

    position: tuple[float, float, float]
    yaw: float
    opening: float
    source: str = "analytic"  # analytic | labels | predicted | …

    def to_dict(self) -> dict:
        return {"position": [round(v, 5) for v in self.position], "yaw": round(self.yaw, 5),
                "opening": round(self.opening, 5), "source": self.source}


def analytic_top_grasp(points: np.ndarray, max_opening: float) -> GraspPose | None:
    """Grasp across the narrow side of the object's gravity-aligned box, centred and below the
    top. An object wider than the gripper both ways is taken by its rim instead (the fingers
    straddle the outer wall at the end of the narrow axis: bowls, plates, trays). None for
    fewer than 4 points."""
    box = gravity_aligned_box(points)
    if box is None:
        return None
    narrow = int(np.argmin(box.extents[:2]))
    axis = box.rotation[:, narrow]
    yaw = math.atan2(float(axis[1]), float(axis[0]))
    width = float(box.extents[narrow])
    top = float(box.center[2] + box.extents[2] / 2)
    bottom = float(box.center[2] - box.extents[2] / 2)
    floor = bottom + FLOOR_CLEARANCE_M
    if width + FINGER_CLEARANCE_M <= max_opening:
        depth = min(FINGER_DEPTH_M, box.extents[2] / 2)
        z = max(top - depth, floor)
        return GraspPose((float(box.center[0]), float(box.center[1]), z), yaw,
                         width + FINGER_CLEARANCE_M, "analytic")
    # Rim grasp: close along the wide axis on the wall at its end (nearest end first is not
    # needed: both ends are alike for the gravity-aligned box).
    wide = 1 - narrow
    along = box.rotation[:, wide]
    offset = box.extents[wide] / 2 - RIM_INSET_M
    centre = box.center[:2] + along[:2] * offset
    yaw = math.atan2(float(along[1]), float(along[0]))
    z = max(top - RIM_DEPTH_M, floor)
    return GraspPose((float(centre[0]), float(centre[1]), z), yaw,
                     min(2 * RIM_INSET_M + FINGER_CLEARANCE_M + 0.02, max_opening), "analytic rim")


def grasp_from_contacts(contacts: np.ndarray, max_opening: float, source: str = "labels"
                        ) -> GraspPose:
    """A grasp closing on two 3D finger contacts (2, 3)."""
    a, b = np.asarray(contacts, dtype=float)
    d = b - a
    yaw = math.atan2(float(d[1]), float(d[0]))
    centre = (a + b) / 2
    opening = min(float(np.linalg.norm(d[:2])) + FINGER_CLEARANCE_M, max_opening)
    return GraspPose(tuple(float(v) for v in centre), yaw, opening, source)


def lift_rectangle(grasp: Grasp, depth_m: np.ndarray, camera: Camera, max_opening: float,
                   object_mask: np.ndarray | None = None, floor_z: float = 0.0
                   ) -> GraspPose | None:
    """A labelled grasp rectangle as a top-down 3D grasp. With 3D ``contacts`` (simulated
    labels) those are used; otherwise the rectangle's centre is deprojected with the median
    depth around it (the object's pixels when ``object_mask`` is given) and its opening axis —
    image direction (cos θ, −sin θ), θ counter-clockwise as seen — is deprojected at that depth.
    None when there is no depth reading under the rectangle."""
    contacts = getattr(grasp, "contacts", None)
    if contacts is not None:
        return grasp_from_contacts(np.asarray(contacts, dtype=float), max_opening)
    h, w = depth_m.shape
    u0, v0 = int(round(grasp.cx)), int(round(grasp.cy))
    r = max(2, int(round(min(grasp.w, grasp.h) / 4)))
    win = (slice(max(v0 - r, 0), min(v0 + r + 1, h)), slice(max(u0 - r, 0), min(u0 + r + 1, w)))
    z = depth_m[win]
    valid = z > 0
    if object_mask is not None:
        valid &= object_mask[win]
    if not valid.any():
        return None
    zc = float(np.median(z[valid]))
    theta = math.radians(grasp.theta_deg)
    du, dv = math.cos(theta) * grasp.w / 2, -math.sin(theta) * grasp.w / 2
    pix = np.array([[grasp.cx - du, grasp.cy - dv], [grasp.cx + du, grasp.cy + dv],
                    [grasp.cx, grasp.cy]])
    K = np.asarray(camera.K, dtype=float)
    cam = np.stack([(pix[:, 0] - K[0, 2]) / K[0, 0] * zc, (pix[:, 1] - K[1, 2]) / K[1, 1] * zc,
                    np.full(3, zc)], axis=1)
    T = np.asarray(camera.T_world_camera, dtype=float)
    world = cam @ T[:3, :3].T + T[:3, 3]
    d = world[1] - world[0]
    yaw = math.atan2(float(d[1]), float(d[0]))
    opening = min(float(np.linalg.norm(d[:2])) + FINGER_CLEARANCE_M, max_opening)
    surface = world[2]
    z_target = max(float(surface[2]) - FINGER_DEPTH_M, floor_z + FLOOR_CLEARANCE_M)
    return GraspPose((float(surface[0]), float(surface[1]), z_target), yaw, opening, "labels")


# -- candidates for the arm's grasp check ---------------------------------------------------------
PAD_HALF_M = 0.012  # half the finger pad's width across the closing direction
SHIFTS = (0.0, -0.25, 0.25)  # along the object's long side, as a share of its length
TURNS_DEG = (0.0, 20.0, -20.0, 45.0, -45.0, 70.0, -70.0)  # about the narrow-side direction
TIGHT_CLEARANCE_M = 0.016  # a narrower opening for a gap between close neighbours
RIM_DIRECTIONS = 8  # rim grasps tried around wide objects
RIM_VARIANTS = ((RIM_INSET_M, RIM_DEPTH_M), (0.006, 0.008))  # (inset, depth below the top)


def _strip(points: np.ndarray, centre: np.ndarray, closing: np.ndarray, half_width: float
           ) -> np.ndarray:
    """The points between the fingers of a grasp at ``centre`` closing along ``closing``."""
    rel = points[:, :2] - centre
    across = np.array([-closing[1], closing[0]])
    keep = (np.abs(rel @ closing) <= half_width) & (np.abs(rel @ across) <= PAD_HALF_M)
    return points[keep]


def _local_grasp(points: np.ndarray, centre: np.ndarray, yaw: float, max_opening: float,
                 depth: float, clearance: float, source: str) -> GraspPose | None:
    """A top grasp at ``centre`` closing along ``yaw``: opening from the object's extent along
    the closing direction there, height from the local top (a tilted or stepped object's top is
    not its highest point)."""
    closing = np.array([math.cos(yaw), math.sin(yaw)])
    strip = _strip(points, centre, closing, math.inf)  # all of the object between the pads
    if len(strip) < 3:
        return None
    width = 2 * float(np.max(np.abs((strip[:, :2] - centre) @ closing)))
    if width + clearance > max_opening:
        return None
    top, bottom = float(strip[:, 2].max()), float(points[:, 2].min())
    z = max(top - min(depth, (top - bottom) / 2), bottom + FLOOR_CLEARANCE_M)
    return GraspPose((float(centre[0]), float(centre[1]), z), yaw, width + clearance, source)


def top_grasp_candidates(points: np.ndarray, max_opening: float) -> list[GraspPose]:
    """Top grasps on an object's surface points, the likeliest first: across the narrow side
    at the centre, turned, shifted along the long side, deeper, with a tighter opening; then
    rim grasps around the object (the only ones for objects too wide to take whole). The arm
    checks them in this order (``sim.arm``) and executes the first that holds."""
    box = gravity_aligned_box(points, trim=0.0)
    if box is None:
        return []
    pts = np.asarray(points, dtype=np.float64)
    narrow = int(np.argmin(box.extents[:2]))
    wide = 1 - narrow
    axes = box.rotation[:2, :2].T  # rows: the box's x and y directions
    base_yaw = math.atan2(float(axes[narrow][1]), float(axes[narrow][0]))
    long_side = float(box.extents[wide])
    specs = [(s, t, FINGER_DEPTH_M, FINGER_CLEARANCE_M) for s in SHIFTS for t in TURNS_DEG]
    specs += [(0.0, t, 2 * FINGER_DEPTH_M, FINGER_CLEARANCE_M) for t in (0.0, 90.0)]
    specs += [(0.0, 90.0, FINGER_DEPTH_M, FINGER_CLEARANCE_M)]
    specs += [(s, t, FINGER_DEPTH_M, TIGHT_CLEARANCE_M) for s in SHIFTS for t in (0.0, 90.0)]
    out: list[GraspPose] = []
    for shift, turn, depth, clearance in specs:
        at = box.center[:2] + axes[wide] * shift * long_side
        g = _local_grasp(pts, at, base_yaw + math.radians(turn), max_opening, depth, clearance,
                         "analytic")
        if g is not None and g not in out:
            out.append(g)
    for inset, depth in RIM_VARIANTS:
        out += rim_grasp_candidates(pts, max_opening, inset, depth)
    return out


def rim_grasp_candidates(points: np.ndarray, max_opening: float, inset: float = RIM_INSET_M,
                         depth: float = RIM_DEPTH_M) -> list[GraspPose]:
    """Rim grasps around an object: the fingers straddle its outermost wall in each of
    ``RIM_DIRECTIONS`` directions from its centre (bowls, plates, trays, wide boxes)."""
    pts = np.asarray(points, dtype=np.float64)
    centre = (pts[:, :2].min(axis=0) + pts[:, :2].max(axis=0)) / 2
    bottom = float(pts[:, 2].min())
    out = []
    for k in range(RIM_DIRECTIONS):
        a = 2 * math.pi * k / RIM_DIRECTIONS
        d = np.array([math.cos(a), math.sin(a)])
        reach = float(np.max((pts[:, :2] - centre) @ d))
        at = centre + d * (reach - inset)
        strip = _strip(pts, at, d, inset + 0.01)
        if len(strip) < 3:
            continue
        z = max(float(strip[:, 2].max()) - depth, bottom + FLOOR_CLEARANCE_M)
        out.append(GraspPose((float(at[0]), float(at[1]), z), a,
                             min(2 * inset + FINGER_CLEARANCE_M + 0.02, max_opening),
                             "analytic rim"))
    return out
