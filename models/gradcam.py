"""Grad-CAM of a relation prediction (GVMRN §3.4): which image regions made the head decide
how two objects relate.

The score is the head's logit for the predicted relation of the ordered pair (i, j) plus the
logit of the converse relation for (j, i) — the same two outputs the pipeline averages. Its
gradient with respect to each feature-pyramid level weights that level's channels (global
average of the gradient, Selvaraju et al. 2017); the positive part of the weighted sum, brought
to image size and summed over levels, is the heat map.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from annotator import CHILD, FATHER, NOREL, Scene

from .data import image_from_arrays
from .depth_geometry import depth_geometry_table
from .pipeline import Pipeline

_CONVERSE = {FATHER: CHILD, CHILD: FATHER, NOREL: NOREL}
UNION_SIZE = 224  # the paper crops union boxes to 224 × 224 with a 1:1 aspect


@dataclass(frozen=True)
class PairHeatmap:
    heatmap: np.ndarray  # (H, W) float32 in [0, 1] over the whole image
    union_box: tuple[int, int, int, int]  # exclusive pixel box around both objects
    relation: int  # FATHER, CHILD or NOREL of i with respect to j (what the map explains)
    probability: float  # the head's converse-combined probability of ``relation``


def grad_cam(activations: list[Tensor], gradients: list[Tensor], size: tuple[int, int]) -> Tensor:
    """Grad-CAM over several feature maps (each (1, C, h, w), with its gradient): per map,
    ReLU(Σ_c mean(∂y/∂A_c) · A_c), resized to ``size`` (H, W) and summed; scaled to max 1
    (all zeros when nothing contributes positively)."""
    total = torch.zeros(size)
    for a, g in zip(activations, gradients):
        weights = g.mean(dim=(2, 3), keepdim=True)
        cam = F.relu((weights * a).sum(dim=1, keepdim=True))
        total += F.interpolate(cam, size=size, mode="bilinear", align_corners=False)[0, 0]
    peak = float(total.max())
    return total / peak if peak > 0 else total


def pair_gradcam(pipeline: Pipeline, scene: Scene, boxes: np.ndarray, i: int, j: int,
                 instance_ids: list[int | None] | None = None,
                 relation: int | None = None) -> PairHeatmap:
    """Heat map for the relation of box ``i`` with respect to box ``j`` (indices into
    ``boxes``, pixels) under ``pipeline``'s learned head; ``relation`` defaults to the one the
    head predicts. Raises ValueError when there is nothing to explain."""
    if pipeline.relations is None:
        raise ValueError(f"Grad-CAM needs a learned relation head: the {pipeline.relations_name}"
                         f" relation stage does not look at image features")
    n = len(boxes)
    if not (0 <= i < n and 0 <= j < n) or i == j:
        raise ValueError(f"a pair of two different objects among {n}, not ({i}, {j})")
    model, config = pipeline.feature_model, pipeline.feature_config  # the maps the head pools
    rgbd = config.input == "rgbd"
    depth = scene.depth_m() if rgbd or pipeline.relation_config.depth_geometry else None
    rgb = scene.rgb()
    with torch.enable_grad():
        images, _ = model.transform([image_from_arrays(rgb, depth if rgbd else None)])
        features = model.backbone(images.tensors)
        image_size = tuple(images.image_sizes[0])
        scale = image_size[0] / rgb.shape[0]
        b = torch.as_tensor(np.asarray(boxes, np.float64) * scale, dtype=torch.float32)
        tables = None
        if pipeline.relation_config.depth_geometry:
            pairs = pipeline.relations.candidate_pairs(b, image_size).tolist()
            tables = [torch.from_numpy(depth_geometry_table(scene, np.asarray(boxes), instance_ids,
                                                            pairs, depth))]
        out = pipeline.relations(features, [b], [image_size], tables)[0]
        rows = _rows(out.pairs, n, i, j)
        if not bool(out.scored[list(rows)].any()):
            raise ValueError("the relation filter decided this pair without the network "
                             "(the boxes are far apart): there is no heat map to show")
        probs = (torch.softmax(out.logits[rows[0]], 0)
                 + torch.softmax(out.logits[rows[1]], 0)[[1, 0, 2]]) / 2
        if relation is None:
            relation = int(torch.argmax(probs)) + 1
        score = out.logits[rows[0], relation - 1] + out.logits[rows[1], _CONVERSE[relation] - 1]
        names = [k for k in pipeline.relation_config.feature_names if k in features]
        acts = [features[k] for k in names]
        grads = torch.autograd.grad(score, acts, allow_unused=True)
    pairs_grads = [(a.detach(), g) for a, g in zip(acts, grads) if g is not None]
    padded = tuple(images.tensors.shape[-2:])
    cam = grad_cam([a for a, _ in pairs_grads], [g for _, g in pairs_grads], padded)
    cam = cam[:image_size[0], :image_size[1]].numpy().astype(np.float32)
    heat = cv2.resize(cam, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)
    return PairHeatmap(np.clip(heat, 0, 1), union_of(boxes[i], boxes[j], rgb.shape[:2]),
                       relation, float(probs[relation - 1].detach()))


def _rows(pairs: Tensor, n: int, i: int, j: int) -> tuple[int, int]:
    """Rows of the ordered pairs (i, j) and (j, i) in ``ordered_pairs(n)``."""
    del pairs  # RelationNet.expand always returns every ordered pair in row-major order
    row = lambda a, b: a * (n - 1) + b - (1 if b > a else 0)  # noqa: E731
    return row(i, j), row(j, i)


def union_of(a, b, image_shape: tuple[int, int]) -> tuple[int, int, int, int]:
    h, w = image_shape
    x1, y1 = max(0, int(min(a[0], b[0]))), max(0, int(min(a[1], b[1])))
    x2, y2 = min(w, int(np.ceil(max(a[2], b[2])))), min(h, int(np.ceil(max(a[3], b[3]))))
    return x1, y1, x2, y2


def square_crop(box: tuple[int, int, int, int], image_shape: tuple[int, int]
                ) -> tuple[int, int, int, int]:
    """The smallest square around ``box`` (as the paper crops unions, 1:1), moved inside the
    image where it fits."""
    h, w = image_shape
    x1, y1, x2, y2 = box
    side = min(max(x2 - x1, y2 - y1), h, w)
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    sx = int(np.clip(round(cx - side / 2), 0, w - side))
    sy = int(np.clip(round(cy - side / 2), 0, h - side))
    return sx, sy, sx + side, sy + side


def heatmap_overlay(rgb: np.ndarray, heat: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """``rgb`` blended with a JET colour map of ``heat`` (red = most relevant)."""
    colored = cv2.applyColorMap((np.clip(heat, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET)
    return (rgb * (1 - alpha) + colored[..., ::-1] * alpha).astype(np.uint8)


def _resized(im: np.ndarray, size: int) -> np.ndarray:
    return cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA)


def union_crop(rgb: np.ndarray, union_box: tuple[int, int, int, int], size: int = UNION_SIZE
               ) -> np.ndarray:
    """The square crop of the image around a pair's union box, ``size`` px."""
    x1, y1, x2, y2 = square_crop(union_box, rgb.shape[:2])
    return _resized(np.ascontiguousarray(rgb[y1:y2, x1:x2]), size)


def union_views(rgb: np.ndarray, result: PairHeatmap, size: int = UNION_SIZE
                ) -> tuple[np.ndarray, np.ndarray]:
    """The square union crop of the image and the same crop with the heat map, ``size`` px."""
    x1, y1, x2, y2 = square_crop(result.union_box, rgb.shape[:2])
    crop = np.ascontiguousarray(rgb[y1:y2, x1:x2])
    heat = heatmap_overlay(crop, result.heatmap[y1:y2, x1:x2])
    return _resized(crop, size), _resized(heat, size)
