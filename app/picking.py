"""From the 3D viewer's pointer to the capture: a screen rectangle to an image rectangle, a
click ray to a surface point, two finger contacts to a grasp rectangle (plain functions)."""
from __future__ import annotations

import numpy as np
import viser.transforms as vtf

from annotator import Camera, Grasp, depth_to_points_world

DEFAULT_JAW_PX = 20.0  # VMRD grasp rectangles: h is the jaw size, about 20 px at 640×480


def project_viewer(points: np.ndarray, position: np.ndarray, wxyz: np.ndarray, fov: float,
                   aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """Screen coordinates (0..1, OpenCV: x right, y down) of world ``points`` in the viewer
    camera (viser's camera frame is OpenCV's; ``fov`` vertical), and whether each is in front."""
    R = vtf.SO3(np.asarray(wxyz, dtype=np.float64)).as_matrix()
    cam = (np.asarray(points, np.float64) - np.asarray(position, np.float64)) @ R
    z = cam[:, 2]
    front = z > 1e-6
    t = np.tan(fov / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 0.5 + cam[:, 0] / np.where(front, z, 1.0) / (2.0 * t * aspect)
        v = 0.5 + cam[:, 1] / np.where(front, z, 1.0) / (2.0 * t)
    return np.stack([u, v], axis=1), front


def capture_rect_from_screen(depth_m: np.ndarray, camera: Camera, position, wxyz, fov: float,
                             aspect: float, screen_min, screen_max, stride: int = 2
                             ) -> tuple[int, int, int, int]:
    """The capture-image rectangle around the depth pixels whose 3D points fall inside the
    screen rectangle dragged in the viewer."""
    points, flat = depth_to_points_world(depth_m, camera, stride)
    uv, front = project_viewer(points, position, wxyz, fov, aspect)
    (u0, v0), (u1, v1) = screen_min, screen_max
    inside = front & (uv[:, 0] >= min(u0, u1)) & (uv[:, 0] <= max(u0, u1)) \
        & (uv[:, 1] >= min(v0, v1)) & (uv[:, 1] <= max(v0, v1))
    if not inside.any():
        raise ValueError("the rectangle holds no scene points: drag it over an object")
    cols, rows = flat[inside] % camera.width, flat[inside] // camera.width
    return (int(cols.min()), int(rows.min()), min(int(cols.max()) + stride, camera.width),
            min(int(rows.max()) + stride, camera.height))


def nearest_point_on_ray(points: np.ndarray, origin: np.ndarray, direction: np.ndarray
                         ) -> np.ndarray:
    """The point of ``points`` closest to the click ray, preferring the nearer of nearly
    equal candidates (the visible surface)."""
    if len(points) == 0:
        raise ValueError("the object has no 3D points to click on")
    d = direction / np.linalg.norm(direction)
    rel = np.asarray(points, np.float64) - origin
    along = rel @ d
    off = np.linalg.norm(rel - along[:, None] * d, axis=1)
    tol = off.min() + 0.003
    candidates = np.flatnonzero(off <= tol)
    return np.asarray(points[candidates[np.argmin(along[candidates])]], np.float64)


def grasp_from_contacts(camera: Camera, a: np.ndarray, b: np.ndarray,
                        jaw_px: float = DEFAULT_JAW_PX) -> Grasp:
    """A grasp rectangle (VMRD's convention: centre, opening ``w`` between the fingers, jaw
    size ``h``, angle of the opening in the image) from two finger contacts in the world."""
    T = np.asarray(camera.T_world_camera, np.float64)
    cam = (np.stack([a, b]) - T[:3, 3]) @ T[:3, :3]
    if np.any(cam[:, 2] <= 0):
        raise ValueError("a finger contact lies behind the capture camera")
    uv = cam @ np.asarray(camera.K, np.float64).T
    uv = uv[:, :2] / uv[:, 2:3]
    (u0, v0), (u1, v1) = uv
    w = float(np.hypot(u1 - u0, v1 - v0))
    if w < 1.0:
        raise ValueError("the two finger contacts are the same pixel: click two sides")
    theta = float(np.degrees(np.arctan2(v1 - v0, u1 - u0)))
    return Grasp(float((u0 + u1) / 2), float((v0 + v1) / 2), w, float(jaw_px), theta)
