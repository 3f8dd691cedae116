"""Analytic test scenes: axis-aligned boxes on a table, ray-cast exactly with numpy.

No physics and no renderer, so tests of the format, geometry and app run in milliseconds and
know the true answer (every depth pixel lies exactly on a known surface).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from annotator import Camera, LabeledObject, Labels, Relation, bbox_from_mask, write_scene

WIDTH, HEIGHT = 640, 480
TABLE_HALF = 0.5  # the table is a 1 m × 1 m square at z = 0


@dataclass(frozen=True)
class BoxObject:
    instance: int
    category: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    color: tuple[int, int, int]


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_camera for an OpenCV camera (x right, y down, z forward) at ``eye``."""
    f = target - eye
    f = f / np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r = r / np.linalg.norm(r)
    d = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.stack([r, d, f], axis=1)
    T[:3, 3] = eye
    return T


def default_camera(eye=(0.55, -0.25, 0.6), target=(0.0, 0.0, 0.05)) -> Camera:
    fy = HEIGHT / (2 * np.tan(np.deg2rad(50) / 2))
    K = np.array([[fy, 0, WIDTH / 2], [0, fy, HEIGHT / 2], [0, 0, 1.0]])
    return Camera(WIDTH, HEIGHT, K, look_at(np.asarray(eye, float), np.asarray(target, float)))


def stacked_boxes(n_objects: int) -> tuple[list[BoxObject], list[Relation]]:
    """A tower of ``n_objects - 1`` boxes plus one box beside it (n ≥ 3); relations child→parent."""
    palette = [(200, 60, 50), (60, 160, 70), (50, 90, 200), (220, 180, 40), (150, 70, 180),
               (40, 170, 170), (230, 120, 30), (120, 120, 120)]
    tower = n_objects - 1 if n_objects >= 3 else n_objects
    boxes, relations, z = [], [], 0.0
    for k in range(tower):
        half = 0.12 - 0.02 * k
        height = 0.05
        boxes.append(BoxObject(k + 1, "box" if k % 2 == 0 else "book", (-half, -half * 0.8, z),
                               (half, half * 0.8, z + height), palette[k % len(palette)]))
        if k > 0:
            relations.append(Relation(child=k + 1, parent=k))
        z += height
    if tower < n_objects:
        k = n_objects - 1
        boxes.append(BoxObject(k + 1, "block", (0.18, 0.05, 0.0), (0.26, 0.13, 0.07),
                               palette[k % len(palette)]))
    return boxes, relations


def ray_cast(camera: Camera, boxes: list[BoxObject]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planar depth (m), instance ids and RGB of boxes on the table (slab intersection)."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    K, T = camera.K, camera.T_world_camera
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1],
                       np.ones_like(u)], axis=-1)  # pixel centres at integer coordinates
    dirs = rays_c @ T[:3, :3].T
    origin = T[:3, 3]
    t_best = np.full(u.shape, np.inf)
    inst = np.zeros(u.shape, np.uint16)
    rgb = np.full(u.shape + (3,), 30, np.uint8)
    # table plane z = 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = -origin[2] / dirs[..., 2]
    hit = origin + dirs * t_plane[..., None]
    on_table = (t_plane > 0) & (np.abs(hit[..., 0]) <= TABLE_HALF) & (np.abs(hit[..., 1]) <= TABLE_HALF)
    t_best[on_table] = t_plane[on_table]
    rgb[on_table] = (180, 150, 110)
    for box in boxes:
        lo, hi = np.asarray(box.lo), np.asarray(box.hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - origin) / dirs
            t2 = (hi - origin) / dirs
        t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
        h = (t_near <= t_far) & (t_near > 0) & (t_near < t_best)
        t_best[h] = t_near[h]
        inst[h] = box.instance
        rgb[h] = box.color
    depth = np.where(np.isfinite(t_best), t_best, 0.0)  # rays_c has z = 1 → t is planar depth
    return depth, inst, rgb


def make_box_scene(folder: Path, n_objects: int = 3, scene_id: str = "box-scene",
                   camera: Camera | None = None) -> Path:
    """Write a valid native-format scene of stacked boxes into ``folder / scene_id``."""
    camera = camera or default_camera()
    boxes, relations = stacked_boxes(n_objects)
    depth, inst, rgb = ray_cast(camera, boxes)
    objects = []
    for box in boxes:
        bbox = bbox_from_mask(inst == box.instance)
        if bbox is None:
            continue
        objects.append(LabeledObject(box.instance, box.category, bbox, box.instance))
    labels = Labels(tuple(objects), tuple(relations), "labeled", None, "tests")
    scene = {
        "id": scene_id,
        "source": "synthetic",
        "camera": camera.to_dict(),
        "generator": {"name": "tests.scene_factory", "n_objects": n_objects},
        "provenance": {"tool": "tests"},
        "objects": [{"instance": b.instance, "category": b.category,
                     "asset": {"kind": "box", "lo": list(b.lo), "hi": list(b.hi)}} for b in boxes],
    }
    out = Path(folder) / scene_id
    depth_mm = np.round(depth * 1000).astype(np.uint16)
    write_scene(out, scene, labels, rgb, depth_mm, inst)
    return out
