"""A new object from a rectangle: the front-most connected depth segment above the table.

Pure logic on arrays (numpy, opencv). Inside the rectangle, pixels with a depth reading more
than ``min_height`` above the table plane (world z = 0) are joined into segments wherever
neighbouring depths (and colours) are continuous; the segment nearest the camera is the
object. Pixels already belonging to a labelled instance are left out, so a second rectangle
over a stack finds the next object.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .geometry import bbox_from_mask, depth_to_points_camera, transform_points
from .scene import Camera

MIN_HEIGHT_M = 0.006  # above the table plane: table noise is not an object
DEPTH_STEP = 0.03  # relative depth jump between neighbours that separates two segments
COLOR_STEP = 90.0  # RGB distance between neighbours that separates two segments
MIN_PIXELS = 30


@dataclass(frozen=True)
class Segment:
    mask: np.ndarray  # (H, W) bool, full image
    bbox: tuple[int, int, int, int]  # 0-based, x2/y2 exclusive
    points: np.ndarray  # (N, 3) world points of the mask


def _clip_rect(rect, camera: Camera) -> tuple[int, int, int, int]:
    x1, y1, x2, y2 = (int(round(v)) for v in rect)
    x1, x2 = sorted((max(0, min(camera.width, x1)), max(0, min(camera.width, x2))))
    y1, y2 = sorted((max(0, min(camera.height, y1)), max(0, min(camera.height, y2))))
    if x2 - x1 < 2 or y2 - y1 < 2:
        raise ValueError(f"the rectangle {list(rect)} covers less than 2×2 pixels of the image")
    return x1, y1, x2, y2


def segment_rectangle(depth_m: np.ndarray, rgb: np.ndarray | None, camera: Camera,
                      rect: tuple[float, float, float, float],
                      occupied: np.ndarray | None = None, min_height: float = MIN_HEIGHT_M,
                      depth_step: float = DEPTH_STEP, color_step: float = COLOR_STEP
                      ) -> Segment:
    """The front-most segment inside ``rect`` (x1, y1, x2, y2 pixels). ``occupied`` (H, W)
    bool marks pixels of objects already labelled. Raises ValueError when nothing stands
    above the table there."""
    x1, y1, x2, y2 = _clip_rect(rect, camera)
    z = depth_m[y1:y2, x1:x2].astype(np.float64)
    sub_cam = Camera(x2 - x1, y2 - y1, _shifted_K(camera.K, x1, y1), camera.T_world_camera)
    pts_cam, flat = depth_to_points_camera(z.astype(np.float32), sub_cam)
    height = np.full(z.shape, -np.inf)
    height.reshape(-1)[flat] = transform_points(camera.T_world_camera, pts_cam)[:, 2]
    fg = (z > 0) & (height > min_height)
    if occupied is not None:
        fg &= ~occupied[y1:y2, x1:x2]
    if fg.sum() < MIN_PIXELS:
        raise ValueError("nothing stands above the table inside this rectangle")
    cut = discontinuities(z, rgb[y1:y2, x1:x2] if rgb is not None else None,
                           depth_step, color_step)
    n, comp = cv2.connectedComponents((fg & ~cut).astype(np.uint8), connectivity=4)
    best, best_depth = 0, np.inf
    sizes = np.bincount(comp.ravel(), minlength=n)
    floor = max(MIN_PIXELS, 0.05 * fg.sum())
    for label in range(1, n):
        if sizes[label] < floor:
            continue
        d = float(np.median(z[comp == label]))
        if d < best_depth:
            best, best_depth = label, d
    if best == 0:
        raise ValueError("no segment inside this rectangle is large enough to be an object")
    local = comp == best
    # Give back the cut pixels along the segment's own rim (same surface, depth continuous).
    grown = cv2.dilate(local.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    rim = grown & fg & cut & (np.abs(z - best_depth) < depth_step * best_depth * 4)
    local |= rim
    mask = np.zeros(depth_m.shape, bool)
    mask[y1:y2, x1:x2] = local
    bbox = bbox_from_mask(mask)
    assert bbox is not None
    pts_full, _ = depth_to_points_camera(np.where(mask, depth_m, 0).astype(np.float32),
                                                 camera)
    return Segment(mask, bbox, transform_points(camera.T_world_camera, pts_full))


def _shifted_K(K: np.ndarray, x0: int, y0: int) -> np.ndarray:
    K = np.array(K, dtype=np.float64, copy=True)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def discontinuities(z: np.ndarray, rgb: np.ndarray | None, depth_step: float,
                     color_step: float) -> np.ndarray:
    """Pixels where depth (relative) or colour jumps to a 4-neighbour."""
    cut = np.zeros(z.shape, bool)
    zz = np.where(z > 0, z, np.nan)
    with np.errstate(invalid="ignore"):
        dx = np.abs(np.diff(zz, axis=1)) > depth_step * np.fmin(zz[:, 1:], zz[:, :-1])
        dy = np.abs(np.diff(zz, axis=0)) > depth_step * np.fmin(zz[1:], zz[:-1])
    if rgb is not None:
        c = rgb.astype(np.float32)
        step2 = np.float32(color_step) ** 2  # squared distances: no square roots
        dx |= np.square(np.diff(c, axis=1)).sum(axis=-1) > step2
        dy |= np.square(np.diff(c, axis=0)).sum(axis=-1) > step2
    # mark the far side of each jump, so the nearer surface keeps its rim
    far_x = np.fmax(zz[:, 1:], zz[:, :-1]) == zz[:, 1:]
    cut[:, 1:] |= dx & far_x
    cut[:, :-1] |= dx & ~far_x
    far_y = np.fmax(zz[1:], zz[:-1]) == zz[1:]
    cut[1:] |= dy & far_y
    cut[:-1] |= dy & ~far_y
    return cut


def add_instance(instances: np.ndarray | None, mask: np.ndarray,
                 keep: Iterable[int] | None = None) -> tuple[np.ndarray, int]:
    """A copy of the instance image (zeros when there is none) with ``mask`` set to a new
    instance id, except pixels of the instances in ``keep`` (the labelled objects; pixels of
    deleted objects are taken over). ``keep=None`` keeps every existing instance."""
    base = np.zeros(mask.shape, np.uint16) if instances is None else instances.copy()
    new_id = int(base.max()) + 1
    if new_id > 65535:
        raise ValueError("instances.png is full (65535 instances)")
    protected = base != 0 if keep is None else np.isin(base, list(keep))
    base[mask & ~protected] = new_id
    return base, new_id


def write_instances(path: Path, instances: np.ndarray) -> None:
    """Replace instances.png atomically (rgb.png and depth.png are never touched)."""
    from .images import write_png_atomic

    write_png_atomic(Path(path), instances.astype(np.uint16))
