"""Fitting a predicted top-down grasp to the two-finger hand, from the depth points alone.

A grasp network's rectangle is a few degrees and a centimetre off. For a box 6.5 cm across
and a hand that opens to 8 cm that is enough for a finger to land on the box: in simulation
most failures of the network's top-1 grasp were the open hand colliding (docs/notes/handfit.md).
Real systems check the open hand against the depth image before they move; this module does
that for a top-down approach and refines the grasp as it goes:

1. turn the closing axis by 0°, ±5°, … ±90° (the network's angle first);
2. along the finger line (a band as wide as the pads) every seen point above the fingertips is
   an obstacle; obstacles closer than a finger's thickness form one run, and the fingers
   straddle the run holding the object's point nearest the network's centre (a whole box, one
   wall of a bowl): wider than the opening less the margins → try the next angle;
3. centre the fingers on that run, close at :data:`HEIGHT_SHARE` of the object's seen
   height above its lowest seen point — the table, or the object it stands on — (but keep the
   fingertips :data:`FINGERTIP_CLEARANCE_M` above the table);
4. reject the pose when any seen point (this object's or another's) lies in the open fingers'
   or the palm's volume.

Plain functions on arrays: points are world coordinates with the table at z = 0 (as every
scene here; ``table_z`` otherwise).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grasp_pose import GripperPose, roll_of

HEIGHT_SHARE = 0.8  # of the seen height above the table, where the pads close (chosen on the
# sample scenes' lifted label rectangles: 0.5 → 9, 0.7 → 16, 0.8 → 21, 1.0 → 19 of 57 held)
FINGERTIP_CLEARANCE_M = 0.02  # lowest pad centre: the pads reach ~1.2 cm beyond it
TURNS_DEG = (0.0, *(sign * k for k in range(5, 91, 5) for sign in (1, -1)))[:-1]  # 0, ±5 … 90
TABLE_TOLERANCE_M = 0.004  # points this close to the table plane are the table
TOP_DOWN_COS = 0.95  # approaches within ~18° of straight down are fitted


@dataclass(frozen=True)
class HandGeometry:
    """The Franka Panda hand (sim.panda_hand's meshes), in metres, about the closing centre:
    x = closing axis, z = up."""

    opening_m: float = 0.08  # both fingers at their limit
    pad_width_m: float = 0.021  # finger extent across the closing axis
    finger_thickness_m: float = 0.02  # finger extent along the axis, outside the opening
    fingertip_below_m: float = 0.012  # the pads reach this far below the closing centre
    palm_above_m: float = 0.034  # the palm's underside above the closing centre
    palm_half_length_m: float = 0.104  # along the closing axis
    palm_half_width_m: float = 0.032
    margin_m: float = 0.003  # clearance kept on every side


@dataclass(frozen=True)
class HandFit:
    """``fits``: a collision-free pose was found; then ``centre`` (where the pads close, world),
    ``closing`` (unit, horizontal), ``width_m`` (object between the fingers), ``turned_deg``
    (from the network's angle) and ``shift_m`` (of the centre along the axis). Otherwise
    ``reason`` says why the network's own angle failed."""

    fits: bool
    reason: str
    centre: np.ndarray | None = None
    closing: np.ndarray | None = None
    width_m: float = float("nan")
    turned_deg: float = 0.0
    shift_m: float = 0.0

    def pose(self, clearance_m: float = 0.01) -> GripperPose | None:
        """The fitted grasp as a top-down gripper pose: ``position`` where the pads close,
        opened to the object's width plus ``clearance_m`` each side; None when it does not fit."""
        if not self.fits:
            return None
        closing = np.asarray(self.closing, float)
        return GripperPose(np.asarray(self.centre, float), np.array([0.0, 0.0, -1.0]), closing,
                           roll_of(closing, "table"), float(self.width_m + 2 * clearance_m), 0.0)

    def summary(self) -> str:
        """One line for people: how the grasp was changed, or why it does not fit."""
        if not self.fits:
            return f"the hand does not fit: {self.reason}"
        return (f"fitted to the hand: turned {self.turned_deg:+.0f}°, moved "
                f"{100 * abs(self.shift_m):.1f} cm, {100 * self.width_m:.1f} cm between the fingers")

    def to_dict(self) -> dict:
        out: dict = {"fits": self.fits, "reason": self.reason}
        if self.fits:
            out.update(centre=[round(float(v), 5) for v in self.centre],
                       closing=[round(float(v), 5) for v in self.closing],
                       width_m=round(self.width_m, 4), turned_deg=self.turned_deg,
                       shift_m=round(self.shift_m, 4))
        return out


FITS, TOO_WIDE, COLLISION, NOTHING, NOT_TOP_DOWN = (
    "fits", "wider than the open hand", "the open hand would touch a seen surface",
    "no seen point between the fingers", "approach is not top-down")


def closing_height(top_m: float, bottom_m: float | None = None, table_z: float = 0.0) -> float:
    """World z where the pads close on an object seen from ``bottom_m`` (its lowest seen
    point: the table, or the object it stands on; default the table) up to ``top_m``."""
    bottom = table_z if bottom_m is None else max(bottom_m, table_z)
    return max(bottom + HEIGHT_SHARE * (top_m - bottom), table_z + FINGERTIP_CLEARANCE_M)


def _turned(axis_xy: np.ndarray, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    return np.array([c * axis_xy[0] - s * axis_xy[1], s * axis_xy[0] + c * axis_xy[1]])


def _in_hand(points: np.ndarray, centre: np.ndarray, d: np.ndarray, hand: HandGeometry
             ) -> bool:
    """Whether any point lies in the open fingers' or the palm's volume at ``centre``."""
    rel = points[:, :2] - centre[:2]
    s = np.abs(rel @ d)
    u = np.abs(rel @ np.array([-d[1], d[0]]))
    z = points[:, 2] - centre[2]
    m = hand.margin_m
    inner = hand.opening_m / 2 - m
    fingers = ((s >= inner) & (s <= hand.opening_m / 2 + hand.finger_thickness_m + m)
               & (u <= hand.pad_width_m / 2 + m) & (z >= -hand.fingertip_below_m - m))
    palm = ((s <= hand.palm_half_length_m + m) & (u <= hand.palm_half_width_m + m)
            & (z >= hand.palm_above_m - m))
    return bool(fingers.any() or palm.any())


def _grasped_run(s: np.ndarray, on_target: np.ndarray, gap_m: float) -> tuple[float, float] | None:
    """The (lo, hi) extent along the axis of the run of obstacle positions ``s`` (split where
    two are more than ``gap_m`` apart: a finger fits there) that holds the target position
    nearest the grasp centre; None when no obstacle is on the target."""
    if not on_target.any():
        return None
    order = np.argsort(s)
    s, on_target = s[order], on_target[order]
    breaks = np.flatnonzero(np.diff(s) > gap_m)
    run_of = np.searchsorted(breaks, np.arange(len(s)), side="left")
    targets = np.flatnonzero(on_target)
    k = run_of[targets[np.argmin(np.abs(s[targets]))]]
    members = s[run_of == k]
    return float(members[0]), float(members[-1])


def fit_grasp(pose: GripperPose, on_object: np.ndarray, scene_points: np.ndarray,
              hand: HandGeometry = HandGeometry(), turns_deg: tuple[float, ...] = TURNS_DEG,
              table_z: float = 0.0) -> HandFit:
    """The first turn of the grasp's closing axis (in ``turns_deg`` order) at which the open
    hand fits around a part of the object and touches no seen point. ``scene_points``: world
    (N, 3), everything the camera saw; ``on_object`` (N,) bool: the grasped object's points.

    Along the finger line (a band as wide as the pads) every seen point above the fingertips
    is an obstacle; obstacles closer than a finger's thickness form one run (a finger cannot
    pass between them). The fingers straddle the run that holds the object's point nearest the
    network's centre — the whole object for a box, one wall for a bowl's rim — so it must be
    narrower than the opening; then no seen point may lie in the fingers' or the palm's
    volume (:func:`_in_hand`)."""
    if -float(pose.approach[2]) < TOP_DOWN_COS:
        return HandFit(False, NOT_TOP_DOWN)
    pts = np.asarray(scene_points, np.float64).reshape(-1, 3)
    mine = np.asarray(on_object, bool).reshape(-1)
    if len(mine) != len(pts):
        raise ValueError(f"on_object: expected {len(pts)} flags (one per point), got {len(mine)}")
    reach = hand.palm_half_length_m + hand.opening_m  # nothing farther can meet the hand
    keep = (np.isfinite(pts).all(axis=1) & (pts[:, 2] > table_z + TABLE_TOLERANCE_M)
            & (np.abs(pts[:, :2] - np.asarray(pose.position[:2])).max(axis=1) <= reach))
    pts, mine = pts[keep], mine[keep]
    axis = np.asarray(pose.closing[:2], np.float64)
    if not mine.any() or np.linalg.norm(axis) < 1e-9:
        return HandFit(False, NOTHING)
    axis = axis / np.linalg.norm(axis)
    origin = np.asarray(pose.position[:2], np.float64)
    # an object on another one starts where that one ends: its lowest seen point, not the
    # table; one seen down to within the fingertip clearance stands on the table
    bottom = float(np.percentile(pts[mine, 2], 2.0))
    if bottom < table_z + FINGERTIP_CLEARANCE_M:
        bottom = table_z
    rel = pts[:, :2] - origin
    gap = hand.finger_thickness_m + 2 * hand.margin_m
    first_reason = None
    for degrees in turns_deg:
        d = _turned(axis, degrees)
        s, u = rel @ d, rel @ np.array([-d[1], d[0]])
        band = np.abs(u) <= hand.pad_width_m / 2 + hand.margin_m
        near = band & mine & (np.abs(s) <= gap)
        reason = NOTHING
        if near.any():
            z_close = closing_height(float(np.percentile(pts[near, 2], 90.0)), bottom, table_z)
            tall = band & (pts[:, 2] >= z_close - hand.fingertip_below_m - hand.margin_m)
            run = _grasped_run(s[tall], mine[tall], gap)
            if run is not None:
                width = run[1] - run[0]
                shift = (run[0] + run[1]) / 2
                centre = np.array([*(origin + shift * d), z_close])
                if width > hand.opening_m - 2 * hand.margin_m:
                    reason = TOO_WIDE
                elif _in_hand(pts, centre, d, hand):
                    reason = COLLISION
                else:
                    return HandFit(True, FITS, centre, np.array([d[0], d[1], 0.0]), width,
                                   float(degrees), shift)
        first_reason = first_reason or reason
    return HandFit(False, first_reason or NOTHING)
