"""Instances from the segmenter's maps: connected object regions between predicted boundaries.

Pure numpy/scipy on per-pixel probabilities, so it is tested on hand-made maps:
1. foreground = pixels whose most likely class is not the background;
2. seeds = foreground pixels off a boundary, split into 4-connected components (small ones
   dropped: specks of a boundary that did not close). A boundary is where the boundary
   probability passes its threshold or where the most likely category changes between two
   objects;
3. every other foreground pixel joins its nearest seed (boundary pixels belong to an object);
4. an instance's category is the arg-max of its pixels' mean class probabilities; its score is
   that mean probability. Each instance is also reported with its second most likely category
   at that category's probability, as a box detector reports one box per class: the detection
   mAP counts it when the first guess was wrong.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from annotator import bbox_from_mask


@dataclass(frozen=True)
class Instance:
    mask: np.ndarray  # (h, w) bool at the maps' resolution
    category: int  # index into the segmenter's categories (0-based, background excluded)
    score: float
    class_probs: np.ndarray  # (n_categories,) mean probabilities over the mask, renormalised


def instances_from_maps(semantic_prob: np.ndarray, boundary_prob: np.ndarray,
                        boundary_threshold: float = 0.5, min_seed_px: int = 6,
                        min_area_px: int = 20) -> list[Instance]:
    """``semantic_prob`` (C+1, h, w) softmax with channel 0 = background; ``boundary_prob``
    (h, w). Instances sorted by score, highest first."""
    best = np.argmax(semantic_prob, axis=0)
    foreground = best != 0
    kernel = np.ones((3, 3), np.uint8)
    best8 = best.astype(np.uint8)
    lowest = cv2.erode(np.where(foreground, best8, 255).astype(np.uint8), kernel)
    category_edge = foreground & ((cv2.dilate(best8, kernel) > best8) | (lowest < best8))
    edge = (boundary_prob >= boundary_threshold) | category_edge
    seeds = foreground & ~edge
    n, labels, stats, _ = cv2.connectedComponentsWithStats(seeds.astype(np.uint8), connectivity=4)
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_seed_px)
    labels[np.isin(labels, small)] = 0
    if not labels.any():
        return []
    # every foreground pixel takes the label of its nearest seed pixel
    _, (rows, cols) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    grown = np.where(foreground, labels[rows, cols], 0)
    out = []
    class_maps = semantic_prob[1:]
    for value in np.unique(grown):
        if value == 0:
            continue
        mask = grown == value
        if mask.sum() < min_area_px:
            continue
        probs = class_maps[:, mask].mean(axis=1)
        probs = probs / max(float(probs.sum()), 1e-9)
        k = int(np.argmax(probs))
        out.append(Instance(mask, k, float(probs[k]), probs))
    out.sort(key=lambda inst: -inst.score)
    return out


def instance_image(instances: list[Instance], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) uint16 image of ``instances`` (value k + 1 for the k-th) scaled to ``shape``
    = (H, W) with nearest-neighbour sampling."""
    h, w = instances[0].mask.shape if instances else shape
    small = np.zeros((h, w), np.uint16)
    for k, inst in enumerate(instances):
        small[inst.mask] = k + 1
    return cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)


def mask_box(mask: np.ndarray, scale_x: float, scale_y: float) -> tuple[float, float, float, float]:
    """Exclusive pixel box of ``mask`` in an image ``scale`` times larger."""
    x1, y1, x2, y2 = bbox_from_mask(mask)
    return x1 * scale_x, y1 * scale_y, x2 * scale_x, y2 * scale_y
