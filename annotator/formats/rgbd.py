"""RGB-D captures in the layout of Open3D's RealSense recorder: each frame an unlabelled scene.

::

    <capture>/color/NNNNNN.jpg|png
    <capture>/depth/NNNNNN.png        uint16, ``depth_scale`` units per metre (default 1000)
    <capture>/camera_intrinsic.json   {"width", "height", "intrinsic_matrix": 9 numbers,
                                       column-major} as open3d.io.write_pinhole_camera_intrinsic

The table is found by RANSAC (open3d's ``segment_plane``) on the frame's points and the world
frame put on it: z up, the table at z = 0. A frame without a clear plane is imported with the
camera as the world frame and a warning. open3d is imported only when a frame needs it.
"""
from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
from PIL import Image

from ..errors import FormatError
from ..geometry import depth_to_points_camera
from ..labels import Labels
from ..native_format import SCENE_SCHEMA
from ..scene import Camera
from .output import prepare_out, scene_target, write_scene_folder
from .report import ImportReport
from .table_frame import pose_from_plane

COLOR_EXTENSIONS = (".jpg", ".jpeg", ".png")
PLANE_DISTANCE_M = 0.01  # RANSAC inlier band: a table is flat to about a centimetre
PLANE_MIN_FRACTION = 0.15  # a table covers a good part of a tabletop view
PLANE_MIN_POINTS = 300
MAX_RANGE_M = 5.0  # a RealSense reads nothing useful beyond this
STRIDE = 4
SEED = 0
Progress = Callable[[Iterable, int], Iterable]


def read_intrinsics(path: Path) -> tuple[int, int, np.ndarray]:
    """(width, height, K) from an Open3D ``camera_intrinsic.json``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(path, "file", "an existing camera_intrinsic.json (it is missing)") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(path, "file", f"valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise FormatError(path, "(top level)", "an object with width, height, intrinsic_matrix")
    w, h = data.get("width"), data.get("height")
    for name, v in (("width", w), ("height", h)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise FormatError(path, name, f"a positive integer, got {v!r}")
    m = data.get("intrinsic_matrix")
    try:
        K = np.asarray(m, dtype=np.float64).reshape(3, 3).T  # column-major on disk
    except (TypeError, ValueError):
        raise FormatError(path, "intrinsic_matrix", "9 numbers (column-major 3×3)") from None
    if (not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0
            or not np.allclose(K[2], [0, 0, 1])):
        raise FormatError(path, "intrinsic_matrix", "[fx, 0, 0, 0, fy, 0, cx, cy, 1] with fx, fy > 0")
    K[0, 1] = K[1, 0] = 0.0  # pinhole without skew, as the native format expects
    return w, h, K


def find_table(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The dominant plane (a, b, c, d) of camera-frame ``points`` and its inliers, by RANSAC, or
    None when no plane holds enough of them to be a table."""
    if len(points) < PLANE_MIN_POINTS:
        return None
    import open3d as o3d  # heavy: only when a frame needs it

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    o3d.utility.random.seed(SEED)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    plane, inliers = cloud.segment_plane(distance_threshold=PLANE_DISTANCE_M, ransac_n=3,
                                         num_iterations=1000)
    if len(inliers) < max(PLANE_MIN_POINTS, PLANE_MIN_FRACTION * len(points)):
        return None
    return np.asarray(plane), points[np.asarray(inliers)]


def _capture_name(src: Path) -> str:
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", src.resolve().name).lstrip("._-")
    return name[:80] or "capture"


def _frames(src: Path) -> list[Path]:
    color = src / "color"
    by_stem: dict[str, Path] = {}
    for path in sorted(color.iterdir()):
        if path.suffix.lower() in COLOR_EXTENSIONS and path.is_file():
            by_stem.setdefault(path.stem, path)
    return [by_stem[s] for s in sorted(by_stem)]


def import_rgbd(src: Path, out: Path, depth_scale: float = 1000.0, every: int = 1,
                progress: Progress | None = None) -> ImportReport:
    """Convert every ``every``-th frame of the capture ``src`` into an unlabelled scene in
    ``out``. Raises FormatError when ``src`` is not such a capture or an option is invalid."""
    src, report = Path(src), ImportReport()
    if not (depth_scale > 0 and np.isfinite(depth_scale)):
        raise FormatError(src, "--depth-scale", f"a positive number of units per metre, got {depth_scale}")
    if every < 1:
        raise FormatError(src, "--every", f"a positive integer, got {every}")
    for sub in ("color", "depth"):
        if not (src / sub).is_dir():
            raise FormatError(src, sub, "an Open3D RealSense capture (color/, depth/, "
                                        "camera_intrinsic.json)")
    width, height, K = read_intrinsics(src / "camera_intrinsic.json")
    frames = _frames(src)[::every]
    out = prepare_out(out)
    name = _capture_name(src)
    for color_path in (progress(frames, len(frames)) if progress else frames):
        _import_frame(src, out, name, color_path, width, height, K, depth_scale, report)
    return report


def _import_frame(src: Path, out: Path, name: str, color_path: Path, width: int, height: int,
                  K: np.ndarray, depth_scale: float, report: ImportReport) -> None:
    stem = color_path.stem
    scene_id = f"{name}-{stem}"
    target, why = scene_target(out, scene_id)
    if target is None:
        report.problem(color_path, 0, why)
        return
    depth_path = src / "depth" / f"{stem}.png"
    try:
        with Image.open(color_path) as img:  # the header: pixels are decoded when written
            color_size = img.size
    except Exception as exc:  # PIL raises many types for corrupt files
        report.problem(color_path, 0, f"a readable colour image ({exc})")
        return
    if not depth_path.exists():
        report.problem(color_path, 0, f"a depth image {depth_path} for this frame (missing)")
        return
    try:
        with Image.open(depth_path) as img:
            img.load()
            mode, depth = img.mode, np.asarray(img)
    except Exception as exc:
        report.problem(depth_path, 0, f"a readable 16-bit PNG ({exc})")
        return
    if mode not in ("I;16", "I;16B", "I;16L", "I") or depth.ndim != 2:
        report.problem(depth_path, 0, f"a 16-bit single-channel PNG, got mode {mode}")
        return
    for path, (w, h) in ((color_path, color_size), (depth_path, depth.shape[::-1])):
        if (w, h) != (width, height):
            report.problem(path, 0, f"{width}×{height} pixels as in camera_intrinsic.json, "
                                    f"got {w}×{h}")
            return
    depth = depth.astype(np.uint16)
    unit = 1.0 / depth_scale
    camera = Camera(width, height, K, np.eye(4), unit)
    depth_m = depth.astype(np.float32) * np.float32(unit)
    depth_m[depth_m > MAX_RANGE_M] = 0
    points, _ = depth_to_points_camera(depth_m, camera, stride=STRIDE)
    table = find_table(points)
    if table is None:
        T = np.eye(4)
        report.warn(depth_path, 0, "no table plane found: imported with the camera as the world "
                                   "frame (z is the viewing direction, not up)")
    else:
        T = pose_from_plane(*table)
    data = {
        "schema": SCENE_SCHEMA, "id": scene_id, "source": "capture",
        "camera": {**camera.to_dict(), "T_world_camera": T.tolist()},
        "generator": {},
        "provenance": {"dataset": "rgbd", "capture": str(src.resolve().name), "frame": stem,
                       "depth_scale": depth_scale, "table_plane": table is not None},
        "objects": [],
    }
    try:
        write_scene_folder(target, data, Labels(), color_path, depth)  # colour kept as it is
    except FormatError as exc:
        report.problem(color_path, 0, f"cannot be converted: {exc}")
        return
    report.written.append(scene_id)
