"""Crop classifier: the category of one segmented object (or "not an object").

The class-agnostic segments (``models.depth_segments``) say where the objects are; this small
CNN says what each one is. It sees a square RGB-D crop around the segment (RGB, height above
the table, the segment's mask) and a vector of metric measurements from the depth points —
the crop is resized to a fixed size, so without them a toy block and a large box would look
alike. Class 0 is "none": pieces of an object, two objects merged into one segment, or table.

Input crop: ``crop_px`` × ``crop_px``, the segment's box enlarged by ``margin`` and made
square, zero outside the image.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import torch
from torch import Tensor, nn

from annotator import Camera, bbox_from_mask, gravity_aligned_box
from annotator import transform_points

from .depth_segments import SegmentConfig
from .segmenter import HEIGHT_SCALE, height_above_table

CROP_CHANNELS = 5  # R, G, B, height above the table, mask
N_FEATURES = 16
NONE = "none"


@dataclass
class ClassifierConfig:
    categories: list[str]  # object categories; class 0 is NONE, class k + 1 is categories[k]
    crop_px: int = 64
    margin: float = 1.2
    channels: list[int] = field(default_factory=lambda: [32, 64, 128, 128])
    segments: SegmentConfig = field(default_factory=SegmentConfig)  # how segments are cut

    def __post_init__(self) -> None:
        if isinstance(self.segments, dict):  # as stored in a checkpoint
            self.segments = SegmentConfig(**self.segments)

    @property
    def classes(self) -> list[str]:
        return [NONE, *self.categories]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class CropExample:
    image: np.ndarray  # (CROP_CHANNELS, s, s) uint8
    features: np.ndarray  # (N_FEATURES,) float32


def _crop_transform(box: tuple[int, int, int, int], size: int, margin: float) -> np.ndarray:
    x1, y1, x2, y2 = box
    side = max(x2 - x1, y2 - y1, 4) * margin
    s = size / side
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    return np.array([[s, 0, size / 2 - s * cx], [0, s, size / 2 - s * cy]], np.float64)


def window_world_points(valid: np.ndarray, depth_m: np.ndarray, camera: Camera,
                        x0: int = 0, y0: int = 0) -> np.ndarray:
    """(n, 3) world points of the ``valid`` pixels of an image window whose top-left pixel is
    (``x0``, ``y0``) — only those: a segment is a small part of the image."""
    rows, cols = np.nonzero(valid)
    z = depth_m[rows, cols].astype(np.float64)
    K = camera.K
    cam = np.stack([(cols + x0 - K[0, 2]) / K[0, 0] * z, (rows + y0 - K[1, 2]) / K[1, 1] * z, z],
                   axis=1)
    return transform_points(camera.T_world_camera, cam)


def segment_features(mask: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray,
                     height: np.ndarray, camera: Camera) -> np.ndarray:
    """Metric measurements of one segment (all roughly in [0, 1]): its gravity-aligned box
    (long and short side, height), top and bottom above the table, pixel area, how much of
    its image box it fills, the box's aspect, mean depth, mean and spread of its colour."""
    out = np.zeros(N_FEATURES, np.float32)
    box = bbox_from_mask(mask)
    if box is None:
        return out
    x1, y1, x2, y2 = box
    window = (slice(y1, y2), slice(x1, x2))  # everything below looks at the segment's box only
    m, depth = mask[window], depth_m[window]
    valid = m & (depth > 0)
    z = height[window][valid]
    world = window_world_points(valid, depth, camera, x1, y1)
    b = gravity_aligned_box(world) if len(world) >= 4 else None
    if b is not None:
        long_side, short_side = sorted(b.extents[:2])[::-1]
        out[0:3] = long_side * 5, short_side * 5, b.extents[2] * 5
    if z.size:
        out[3:5] = np.quantile(z, 0.98) * 5, np.quantile(z, 0.02) * 5
        out[5] = float(np.median(depth[valid])) / 2
        out[6] = float(z.std()) * 10
    area = float(m.sum())
    out[7] = np.sqrt(area) / 100
    out[8] = area / max(1.0, (x2 - x1) * (y2 - y1))
    out[9] = (x2 - x1) / max(1.0, (x2 - x1) + (y2 - y1))
    colour = rgb[window][m].astype(np.float32) / 255
    out[10:13] = colour.mean(axis=0)
    out[13:16] = colour.std(axis=0) * 2
    return out


def crop_example(mask: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, height: np.ndarray,
                 camera: Camera, config: ClassifierConfig) -> CropExample:
    """The classifier's input for one segment (``height``: world z per pixel, see
    ``models.segmenter.height_above_table``)."""
    box = bbox_from_mask(mask) or (0, 0, 1, 1)
    s = config.crop_px
    M = _crop_transform(box, s, config.margin)
    image = np.zeros((CROP_CHANNELS, s, s), np.uint8)
    warped = cv2.warpAffine(rgb, M, (s, s), flags=cv2.INTER_AREA, borderValue=0)
    image[:3] = warped.transpose(2, 0, 1)
    h8 = np.clip(height * HEIGHT_SCALE * 255, 0, 255).astype(np.uint8)
    image[3] = cv2.warpAffine(h8, M, (s, s), flags=cv2.INTER_NEAREST, borderValue=0)
    image[4] = cv2.warpAffine(mask.astype(np.uint8) * 255, M, (s, s), flags=cv2.INTER_NEAREST,
                              borderValue=0)
    return CropExample(image, segment_features(mask, rgb, depth_m, height, camera))


def scene_examples(segments: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, camera: Camera,
                   config: ClassifierConfig) -> list[CropExample]:
    """One example per segment 1..n of a segment image."""
    depth = np.nan_to_num(depth_m.astype(np.float32), nan=0.0, posinf=0.0)
    height = height_above_table(depth, camera)
    return [crop_example(segments == v, rgb, depth, height, camera, config)
            for v in range(1, int(segments.max()) + 1)]


def _conv(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, 2, 1, bias=False), nn.BatchNorm2d(c_out),
                         nn.ReLU(inplace=True),
                         nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.BatchNorm2d(c_out),
                         nn.ReLU(inplace=True))


class CropClassifier(nn.Module):
    """Four stride-2 conv blocks → global average pool, joined with an MLP of the metric
    features → class logits (NONE first)."""

    test_time_flip = True  # classify() averages with the mirror image (an ensemble may not)

    def __init__(self, config: ClassifierConfig) -> None:
        super().__init__()
        self.config = config
        widths = [CROP_CHANNELS, *config.channels]
        self.trunk = nn.Sequential(*[_conv(a, b) for a, b in zip(widths[:-1], widths[1:])])
        self.measure = nn.Sequential(nn.Linear(N_FEATURES, 64), nn.ReLU(inplace=True))
        self.head = nn.Sequential(nn.Linear(widths[-1] + 64, 128), nn.ReLU(inplace=True),
                                  nn.Dropout(0.2), nn.Linear(128, len(config.classes)))

    def forward(self, images: Tensor, features: Tensor) -> Tensor:
        x = self.trunk(images).mean(dim=(2, 3))
        return self.head(torch.cat([x, self.measure(features)], dim=1))


def build_crop_classifier(config: ClassifierConfig) -> CropClassifier:
    if not config.categories:
        raise ValueError("a crop classifier needs at least one category")
    return CropClassifier(config)


def as_tensors(examples: list[CropExample]) -> tuple[Tensor, Tensor]:
    images = torch.from_numpy(np.stack([e.image for e in examples])).float() / 255
    features = torch.from_numpy(np.stack([e.features for e in examples]))
    return images, features


@torch.no_grad()
def classify(model: CropClassifier, examples: list[CropExample], flip: bool = True) -> np.ndarray:
    """(n, 1 + n_categories) class probabilities, NONE first; with ``flip`` (and the model's
    ``test_time_flip``) the mean of the crop's and its mirror image's (training flips crops,
    so both are as likely). ``model``: a CropClassifier or a ClassifierEnsemble."""
    if not examples:
        return np.zeros((0, len(model.config.classes)), np.float32)
    images, features = as_tensors(examples)
    probs = model(images, features).softmax(dim=1)
    if flip and model.test_time_flip:
        probs = (probs + model(images.flip(-1), features).softmax(dim=1)) / 2
    return probs.numpy()
