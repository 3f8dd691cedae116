"""2D images for the GUI panel: the RGB image with boxes and order numbers, the depth map."""
from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from annotator import Labels

from .palette import object_color
from .text_views import object_label

FONT = cv2.FONT_HERSHEY_SIMPLEX


def draw_overlay(rgb: np.ndarray, labels: Labels, order: Mapping[int, int]) -> np.ndarray:
    """Copy of ``rgb`` (H, W, 3 uint8) with each object's box, category and its place in the
    manipulation order (the number in the filled tag)."""
    out = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    h, w = out.shape[:2]
    scale = max(w, h) / 640.0  # text and lines keep their look at any image size
    thickness = max(1, round(2 * scale))
    font_scale = 0.5 * scale
    for obj in labels.objects:
        color = object_color(obj.id)
        x1, y1, x2, y2 = obj.bbox
        cv2.rectangle(out, (x1, y1), (x2 - 1, y2 - 1), color, thickness, cv2.LINE_AA)
        k = order.get(obj.id)
        tag = object_label(obj.category, obj.id, k)  # "2. cup #3", as in 3D and the texts
        (tw, th), base = cv2.getTextSize(tag, FONT, font_scale, thickness)
        ty = y1 - 2 if y1 - th - base - 2 >= 0 else min(y1 + th + base + 2, h - 1)
        tx = min(max(x1, 0), max(w - tw - 4, 0))
        cv2.rectangle(out, (tx, ty - th - base), (tx + tw + 4, ty + 1), color, -1)
        cv2.putText(out, tag, (tx + 2, ty - base + 1), FONT, font_scale, _ink(color), thickness,
                    cv2.LINE_AA)
    return out


def depth_colormap(depth: np.ndarray) -> np.ndarray:
    """(H, W) depth (any unit, 0 = no reading) as an RGB colour map: near is red, far is blue,
    pixels without a reading are black. The range is the 1st–99th percentile of valid depths."""
    depth = np.asarray(depth)
    valid = depth > 0
    out = np.zeros(depth.shape + (3,), dtype=np.uint8)
    if not valid.any():
        return out
    lo, hi = np.percentile(depth[valid], [1, 99])
    span = max(float(hi - lo), 1e-9)
    near = 1.0 - np.clip((depth.astype(np.float32) - lo) / span, 0.0, 1.0)  # 1 = nearest
    bgr = cv2.applyColorMap((near * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[valid] = bgr[valid][:, ::-1]
    return out


def placeholder_image(width: int = 320, height: int = 240, text: str = "no scene") -> np.ndarray:
    """A grey image with ``text``, shown where a scene could not be loaded."""
    img = np.full((height, width, 3), 60, dtype=np.uint8)
    (tw, th), _ = cv2.getTextSize(text, FONT, 0.8, 2)
    cv2.putText(img, text, ((width - tw) // 2, (height + th) // 2), FONT, 0.8, (200, 200, 200),
                2, cv2.LINE_AA)
    return img


def resize_to_width(image: np.ndarray, width: int) -> np.ndarray:
    """Downscale ``image`` to ``width`` pixels wide (never upscales)."""
    h, w = image.shape[:2]
    if w <= width:
        return image
    return cv2.resize(image, (width, round(h * width / w)), interpolation=cv2.INTER_AREA)


def _ink(color: tuple[int, int, int]) -> tuple[int, int, int]:
    """Black or white, whichever reads better on ``color``."""
    r, g, b = color
    return (0, 0, 0) if 0.299 * r + 0.587 * g + 0.114 * b > 140 else (255, 255, 255)
