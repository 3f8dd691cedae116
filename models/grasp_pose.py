"""From an image grasp rectangle to a 3D two-finger gripper pose, and back (seed 003).

Lift: the depth at the rectangle's centre (a robust minimum over a small window: the first
surface the fingers meet), deprojected with K and moved to the world with T_world_camera; the
approach is the table normal (top-down, the default) or the camera's optical axis; the fingers
close along the 3D direction that the image shows at angle θ; the opening in metres is the
pixel width at that depth. :func:`project_pose` is the exact inverse.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotator import Camera, Grasp

APPROACHES = ("table", "camera")
DEPTH_WINDOW_RADIUS = 2  # a 5×5 window
DEPTH_PERCENTILE = 10.0  # "robust minimum": ignores a few speckle pixels


class GraspLiftError(ValueError):
    """A rectangle cannot be lifted to 3D (no depth there, outside the image, degenerate)."""


@dataclass(frozen=True)
class GripperPose:
    """A parallel-jaw grasp in world coordinates (metres)."""

    position: np.ndarray  # (3,) the surface point between the fingers
    approach: np.ndarray  # (3,) unit: the direction the hand moves in to grasp
    closing: np.ndarray  # (3,) unit, ⟂ approach: the direction the fingers travel
    roll: float  # radians in [−π/2, π/2): closing axis about the approach (see roll_of)
    opening_m: float
    jaw_m: float

    @property
    def matrix(self) -> np.ndarray:
        """T_world_gripper: x = closing, z = approach, y = z × x, origin = position."""
        T = np.eye(4)
        T[:3, 0] = self.closing
        T[:3, 1] = np.cross(self.approach, self.closing)
        T[:3, 2] = self.approach
        T[:3, 3] = self.position
        return T

    def to_dict(self) -> dict:
        r = lambda a: [round(float(v), 5) for v in a]  # noqa: E731
        return {"position": r(self.position), "approach": r(self.approach),
                "closing": r(self.closing), "roll_deg": round(float(np.rad2deg(self.roll)), 2),
                "opening_m": round(self.opening_m, 5), "jaw_m": round(self.jaw_m, 5)}


def robust_depth(depth_m: np.ndarray, x: float, y: float, radius: int = DEPTH_WINDOW_RADIUS,
                 percentile: float = DEPTH_PERCENTILE) -> float:
    """A low percentile of the valid depths (finite, > 0) in the window around pixel (x, y)."""
    h, w = depth_m.shape
    if not (np.isfinite(x) and np.isfinite(y)) or not (-0.5 <= x < w - 0.5 and -0.5 <= y < h - 0.5):
        raise GraspLiftError(f"grasp centre ({x:.1f}, {y:.1f}) is outside the {w}×{h} image")
    c, r = int(round(x)), int(round(y))
    win = depth_m[max(r - radius, 0):r + radius + 1, max(c - radius, 0):c + radius + 1]
    vals = win[np.isfinite(win) & (win > 0)]
    if vals.size == 0:
        raise GraspLiftError(f"no depth reading within {2 * radius + 1}×{2 * radius + 1} px of "
                             f"({x:.1f}, {y:.1f})")
    return float(np.percentile(vals, percentile))


def _metres_per_pixel(K: np.ndarray, z: float, theta: float) -> float:
    """Length in metres of one pixel along image direction θ, on the plane at camera depth z."""
    return z * float(np.hypot(np.cos(theta) / K[0, 0], np.sin(theta) / K[1, 1]))


def _ray(K: np.ndarray, x: float, y: float) -> np.ndarray:
    return np.array([(x - K[0, 2]) / K[0, 0], (y - K[1, 2]) / K[1, 1], 1.0])


def _closing_axis(camera: Camera, g: Grasp, approach: np.ndarray, theta: float) -> np.ndarray:
    """The unit world direction ⟂ ``approach`` whose image through the centre runs at θ: the
    plane of the camera centre and the image line meets the plane ⟂ approach in that line."""
    K, R = camera.K, camera.T_world_camera[:3, :3]
    u = np.array([np.cos(theta), np.sin(theta)])
    a, b = _ray(K, g.cx, g.cy), _ray(K, g.cx + u[0], g.cy + u[1])
    normal = R @ np.cross(a, b)  # of the plane through the camera centre and the image line
    d = np.cross(normal, approach)
    n = np.linalg.norm(d)
    if n < 1e-9:
        raise GraspLiftError("the gripper's closing line is seen end-on from this camera")
    d = d / n
    # sign: along +u in the image (only the line matters for the grasp, but keep it stable)
    img = np.linalg.inv(R) @ d
    return d if img[0] * u[0] + img[1] * u[1] >= 0 else -d


def roll_of(closing: np.ndarray, approach_kind: str, camera: Camera | None = None) -> float:
    """Angle of the closing axis from the reference axis, about the approach: world x for a
    top-down approach, camera x for the camera approach (which needs ``camera``); wrapped to
    [−π/2, π/2)."""
    if approach_kind == "table":
        angle = np.arctan2(closing[1], closing[0])
    else:
        c = np.linalg.inv(camera.T_world_camera[:3, :3]) @ closing
        angle = np.arctan2(c[1], c[0])
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def jaw_pixels(g: Grasp, depth_m: np.ndarray, camera: Camera, jaw_m: float) -> float:
    """Image length of a jaw ``jaw_m`` metres across rectangle ``g`` at the depth under its
    centre (how the simulated labels draw the Panda's finger pads); raises GraspLiftError
    when there is no depth there."""
    z = robust_depth(depth_m, g.cx, g.cy)
    return jaw_m / _metres_per_pixel(camera.K, z, np.deg2rad(g.theta_deg) + np.pi / 2)


def lift_grasp(g: Grasp, depth_m: np.ndarray, camera: Camera, approach: str = "table") -> GripperPose:
    """The world gripper pose of image rectangle ``g``; raises GraspLiftError when there is no
    depth under its centre or the rectangle is degenerate."""
    if approach not in APPROACHES:
        raise ValueError(f"approach: expected one of {APPROACHES}, got {approach!r}")
    if not (np.isfinite(g.w) and g.w >= 0 and np.isfinite(g.theta_deg)):
        raise GraspLiftError(f"degenerate grasp rectangle (w={g.w}, θ={g.theta_deg})")
    z = robust_depth(depth_m, g.cx, g.cy)
    K, T = camera.K, camera.T_world_camera
    position = T[:3, :3] @ (_ray(K, g.cx, g.cy) * z) + T[:3, 3]
    a = np.array([0.0, 0.0, -1.0]) if approach == "table" else T[:3, 2] / np.linalg.norm(T[:3, 2])
    theta = np.deg2rad(g.theta_deg)
    closing = _closing_axis(camera, g, a, theta)
    return GripperPose(position=position, approach=a, closing=closing,
                       roll=roll_of(closing, approach, camera),
                       opening_m=g.w * _metres_per_pixel(K, z, theta),
                       jaw_m=max(g.h, 0.0) * _metres_per_pixel(K, z, theta + np.pi / 2))


def project_pose(pose: GripperPose, camera: Camera) -> Grasp:
    """The image rectangle of a gripper pose (inverse of :func:`lift_grasp`)."""
    K, T = camera.K, camera.T_world_camera
    T_cw = np.linalg.inv(T)
    p = T_cw[:3, :3] @ pose.position + T_cw[:3, 3]
    if p[2] <= 0:
        raise GraspLiftError("the gripper pose is behind the camera")
    q = T_cw[:3, :3] @ (pose.position + 0.01 * pose.closing) + T_cw[:3, 3]
    cx, cy = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
    qx, qy = K[0, 0] * q[0] / q[2] + K[0, 2], K[1, 1] * q[1] / q[2] + K[1, 2]
    theta = float(np.arctan2(qy - cy, qx - cx))
    w = pose.opening_m / _metres_per_pixel(K, p[2], theta)
    h = pose.jaw_m / _metres_per_pixel(K, p[2], theta + np.pi / 2)
    return Grasp(float(cx), float(cy), float(w), float(h), float(np.rad2deg(theta)))
