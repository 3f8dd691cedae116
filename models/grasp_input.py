"""The grasp networks' input: a square crop of the scene resampled to the network size.

The crop is the union of the objects' boxes (ground truth or detections) grown by a margin, so
objects fill the small CPU-sized input. Rectangles move between image and network pixels with
the crop's similarity transform (network = (image − origin) · scale).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from annotator import Camera, Grasp

MIN_CROP_PX = 64.0  # a crop never zooms in further than this many image pixels
HEIGHT_GAIN = 10.0  # height above the table in decimetres: objects of 2–15 cm ≈ 0.2–1.5
RGB_MEAN = 0.5


@dataclass(frozen=True)
class CropWindow:
    """Square window of ``side`` image pixels with its top-left corner at (x0, y0), resampled
    to ``size`` network pixels."""

    x0: float
    y0: float
    side: float
    size: int

    @property
    def scale(self) -> float:
        return self.size / self.side

    def to_network(self, g: Grasp) -> Grasp:
        s = self.scale
        return Grasp((g.cx - self.x0) * s, (g.cy - self.y0) * s, g.w * s, g.h * s, g.theta_deg)

    def to_image(self, g: Grasp) -> Grasp:
        s = self.scale
        return Grasp(g.cx / s + self.x0, g.cy / s + self.y0, g.w / s, g.h / s, g.theta_deg)

    def affine(self) -> np.ndarray:
        """2×3 image → network matrix for cv2.warpAffine (pixel centres at integers)."""
        s = self.scale
        return np.array([[s, 0.0, -self.x0 * s], [0.0, s, -self.y0 * s]])

    def jittered(self, rng: np.random.Generator, zoom: float = 0.15, shift: float = 0.1
                 ) -> "CropWindow":
        """Training augmentation: scale the side by 1 ± ``zoom`` and move by ± ``shift`` sides."""
        side = self.side * rng.uniform(1 - zoom, 1 + zoom)
        cx = self.x0 + self.side / 2 + rng.uniform(-shift, shift) * self.side
        cy = self.y0 + self.side / 2 + rng.uniform(-shift, shift) * self.side
        return CropWindow(cx - side / 2, cy - side / 2, side, self.size)


def scene_crop(boxes: np.ndarray, image_size: tuple[int, int], size: int, margin: float = 0.15
               ) -> CropWindow:
    """The square window around the union of ``boxes`` (n, 4) grown by ``margin``; the whole
    image (its longer side) when there are no boxes."""
    h, w = image_size
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    boxes = boxes[np.isfinite(boxes).all(axis=1)]
    if len(boxes) == 0:
        side = float(max(h, w))
        return CropWindow((w - side) / 2, (h - side) / 2, side, size)
    x1, y1 = boxes[:, 0].min(), boxes[:, 1].min()
    x2, y2 = boxes[:, 2].max(), boxes[:, 3].max()
    side = max(x2 - x1, y2 - y1, MIN_CROP_PX) * (1 + 2 * margin)
    return CropWindow((x1 + x2) / 2 - side / 2, (y1 + y2) / 2 - side / 2, float(side), size)


def valid_depth(depth_m: np.ndarray) -> np.ndarray:
    return np.isfinite(depth_m) & (depth_m > 0)


def height_map(depth_m: np.ndarray, camera: Camera, window: CropWindow) -> np.ndarray:
    """(S, S) height above the table (world z, metres) of the crop's pixels; NaN where the
    depth is missing. With an oblique camera the raw depth is dominated by the table's slope
    across the view; the height shows the objects' relief as a top-down depth camera would."""
    S = window.size
    d = np.where(valid_depth(depth_m), depth_m, np.nan).astype(np.float32)
    d = cv2.warpAffine(d, window.affine(), (S, S), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    n = (np.arange(S) / window.scale).astype(np.float64)
    u, v = np.meshgrid(window.x0 + n, window.y0 + n)  # image pixel of each network pixel
    K, T = camera.K, camera.T_world_camera
    ray_z = T[2, 0] * (u - K[0, 2]) / K[0, 0] + T[2, 1] * (v - K[1, 2]) / K[1, 1] + T[2, 2]
    return (d * ray_z + T[2, 3]).astype(np.float32)


def network_input(rgb: np.ndarray | None, depth_m: np.ndarray, camera: Camera,
                  window: CropWindow, kind: str) -> np.ndarray:
    """(C, S, S) float32: the height channel alone ("depth") or RGB then height ("rgbd").
    Height is in decimetres above the table; missing readings (0, NaN) read as the table."""
    if kind not in ("depth", "rgbd"):
        raise ValueError(f"input kind: expected 'depth' or 'rgbd', got {kind!r}")
    h = height_map(depth_m, camera, window)
    h = np.clip(np.nan_to_num(h, nan=0.0) * HEIGHT_GAIN, -0.5, 2.0).astype(np.float32)
    if kind == "depth":
        return h[None]
    if rgb is None:
        raise ValueError("RGB-D input needs an RGB image")
    S = window.size
    c = cv2.warpAffine(np.ascontiguousarray(rgb), window.affine(), (S, S), flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return np.concatenate([c.astype(np.float32).transpose(2, 0, 1) / 255.0 - RGB_MEAN, h[None]])


def turned(a: np.ndarray, k: int, flip: bool) -> np.ndarray:
    """Maps (C, S, S) mirrored (optionally), then turned by ``k`` quarter turns (np.rot90);
    a contiguous array. Only the pixels move: no channel is changed."""
    if flip:
        a = a[..., ::-1]
    if k % 4:
        a = np.rot90(a, k, axes=(1, 2))
    return np.ascontiguousarray(a)


def augment(x: np.ndarray, target: np.ndarray, k: int, flip: bool) -> tuple[np.ndarray, np.ndarray]:
    """Rotate input and target maps by ``k`` quarter turns and optionally mirror them. The
    angle maps follow inside the grasps: a mirror negates sin 2θ; a quarter turn adds 180° to
    2θ (negates both). The background keeps the targets' angle 0."""
    x, t = turned(x, k, flip), turned(target, k, flip).copy()
    inside = t[0] > 0
    if flip:
        t[2][inside] = -t[2][inside]
    if k % 2:
        t[1][inside] = -t[1][inside]
        t[2][inside] = -t[2][inside]
    return x, t


def unaugment_output(output: np.ndarray, k: int, flip: bool) -> np.ndarray:
    """The inverse of :func:`augment` for a network's output maps (4, S, S): turn back by
    ``k`` quarter turns, then undo the mirror. Unlike a target, a prediction has an angle on
    every pixel, so the angle maps change everywhere: a quarter turn negates cos 2θ and sin 2θ,
    a mirror negates sin 2θ."""
    out = np.rot90(output, -k, axes=(1, 2)) if k % 4 else output
    if flip:
        out = out[..., ::-1]
    out = np.ascontiguousarray(out).copy()
    if k % 2:
        out[1:3] = -out[1:3]
    if flip:
        out[2] = -out[2]
    return out


# test-time views, as (quarter turns, mirror): the first n of them are used for n views
TEST_TIME_VIEWS: tuple[tuple[int, bool], ...] = (
    (0, False), (0, True), (1, False), (1, True), (2, False), (2, True), (3, False), (3, True))


def averaged_output(run, x: np.ndarray, views: int = 1) -> np.ndarray:
    """The mean of ``run`` (input (C, S, S) → output (4, S, S)) over the first ``views`` of
    :data:`TEST_TIME_VIEWS`, each output turned back into the input's frame. Averaging cos 2θ
    and sin 2θ (not θ) keeps the angle's wrap-around right."""
    if not 1 <= views <= len(TEST_TIME_VIEWS):
        raise ValueError(f"views must be 1 to {len(TEST_TIME_VIEWS)}, got {views}")
    total = np.zeros((4,) + x.shape[1:], np.float64)
    for k, flip in TEST_TIME_VIEWS[:views]:
        total += unaugment_output(np.asarray(run(turned(x, k, flip)), dtype=np.float64), k, flip)
    return (total / views).astype(np.float32)
