"""RGB-D instance segmenter: a small U-Net that labels every pixel with a category (or table /
background) and marks the boundaries between touching objects; instances are the connected
regions between boundaries (``models.instances``).

Why not a box detector: on this data a from-scratch Faster R-CNN on 2 CPU cores localised worse
than an untrained height-above-table segmentation. Depth makes "where is an object" easy — the
hard part is where one object ends and the next begins, and which category it is — so the
network spends its capacity there, with the height above the table as an input channel (it
does not depend on where the camera stands).

Input: 5 channels at ``width`` × ``height`` (default 320 × 240): RGB in [0, 1], depth / 2 m
and height above the table / 0.4 m, both clamped to [0, 1] (0 where depth has no reading).
Output at half that resolution: ``semantic`` logits (1 + len(categories)) and ``boundary`` logits.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from annotator import Camera

DEPTH_SCALE_M = 2.0
HEIGHT_SCALE = 2.5  # 1 / 0.4 m: stacks up to 40 cm
IN_CHANNELS = 5
BOUNDARY_POS_WEIGHT = 4.0  # object–object boundaries are ~1 % of the pixels


@dataclass
class SegmenterConfig:
    categories: list[str]
    width: int = 320
    height: int = 240
    channels: list[int] = field(default_factory=lambda: [16, 32, 64, 128])
    # Chosen on the val split: objects found at IoU ≥ 0.5 0.61 at 0.5 against 0.55 at 0.8
    # (the even-odds point w / (w + 1) of the boundary loss's positive weight w).
    boundary_threshold: float = 0.5

    @property
    def n_classes(self) -> int:
        return len(self.categories) + 1  # 0 = table / background

    @property
    def output_size(self) -> tuple[int, int]:
        """(height, width) of the output maps: half the input."""
        return self.height // 2, self.width // 2

    def to_dict(self) -> dict:
        return asdict(self)


def height_above_table(depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """(H, W) float32 world z of every pixel (0 where depth has no reading)."""
    K = camera.K
    h, w = depth_m.shape
    T = np.asarray(camera.T_world_camera, dtype=np.float32)
    # world z = (T20·(u − cx)/fx + T21·(v − cy)/fy + T22)·depth + T23, one row and one column
    # of factors broadcast over the image
    u = (np.arange(w, dtype=np.float32) - np.float32(K[0, 2])) / np.float32(K[0, 0])
    v = (np.arange(h, dtype=np.float32) - np.float32(K[1, 2])) / np.float32(K[1, 1])
    factor = T[2, 0] * u[None, :] + T[2, 1] * v[:, None] + T[2, 2]
    z = factor * depth_m + T[2, 3]
    return np.where(depth_m > 0, z, 0.0).astype(np.float32)


def segmenter_input(rgb: np.ndarray, depth_m: np.ndarray, camera: Camera,
                    size: tuple[int, int] = (320, 240)) -> np.ndarray:
    """(5, h, w) float16 network input for an image pair, resized to ``size`` = (w, h).
    float16 keeps a training set in memory small (1500 scenes at 320 × 240: 1.2 GB)."""
    w, h = size
    height = height_above_table(depth_m, camera)
    small_rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    # nearest: averaging depth across an object's edge makes points that exist nowhere
    small_depth = cv2.resize(depth_m, (w, h), interpolation=cv2.INTER_NEAREST)
    small_height = cv2.resize(height, (w, h), interpolation=cv2.INTER_NEAREST)
    channels = [small_rgb[..., 0], small_rgb[..., 1], small_rgb[..., 2],
                np.clip(small_depth / DEPTH_SCALE_M, 0, 1),
                np.clip(small_height * HEIGHT_SCALE, 0, 1)]
    return np.stack(channels).astype(np.float16)


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class _Up(nn.Module):
    """Upsample ×2, concatenate the encoder's skip, 1×1 to mix then a 3×3 block."""

    def __init__(self, c_in: int, c_skip: int, c_out: int) -> None:
        super().__init__()
        self.mix = nn.Sequential(nn.Conv2d(c_in + c_skip, c_out, 1, bias=False),
                                 nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))
        self.conv = nn.Sequential(nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False),
                                  nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.conv(self.mix(torch.cat([x, skip], dim=1)))


class Segmenter(nn.Module):
    """U-Net: strides 2 / 4 / 8 / 16 down, back up to stride 2; two 1×1 heads."""

    def __init__(self, config: SegmenterConfig) -> None:
        super().__init__()
        self.config = config
        c1, c2, c3, c4 = config.channels
        self.stem = _block(IN_CHANNELS, c1, stride=2)  # /2
        self.down2 = _block(c1, c2, stride=2)  # /4
        self.down3 = _block(c2, c3, stride=2)  # /8
        self.down4 = _block(c3, c4, stride=2)  # /16
        self.up3 = _Up(c4, c3, c3)
        self.up2 = _Up(c3, c2, c2)
        self.up1 = _Up(c2, c1, c1)
        self.semantic = nn.Conv2d(c1, config.n_classes, 1)
        self.boundary = nn.Conv2d(c1, 1, 1)

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        s1 = self.stem(x)
        s2 = self.down2(s1)
        s3 = self.down3(s2)
        s4 = self.down4(s3)
        d3 = self.up3(s4, s3)
        d2 = self.up2(d3, s2)
        d1 = self.up1(d2, s1)
        return {"semantic": self.semantic(d1), "boundary": self.boundary(d1)[:, 0],
                "features": {"0": d1, "1": d2, "2": d3}}


def build_segmenter(config: SegmenterConfig) -> Segmenter:
    if not config.categories:
        raise ValueError("a segmenter needs at least one category")
    return Segmenter(config)


@torch.no_grad()
def segment(model: Segmenter, rgb: np.ndarray, depth_m: np.ndarray, camera: Camera
            ) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (C+1, h, w) class probabilities and (h, w) boundary probabilities of one
    image, at the segmenter's output resolution."""
    cfg = model.config
    x = torch.from_numpy(segmenter_input(rgb, depth_m, camera, (cfg.width, cfg.height))).float()
    out = model(x[None])
    return (out["semantic"][0].softmax(0).numpy(), out["boundary"][0].sigmoid().numpy())
