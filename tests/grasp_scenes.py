"""Analytic box scenes with hand-made grasp rectangles (across each box's visible face)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from annotator import Grasp, load_labels, load_scene, save_labels
from tests.scene_factory import make_box_scene


def hand_made_grasps(instances: np.ndarray, instance: int) -> tuple[Grasp, ...]:
    """One rectangle at the mask's centroid, closing along the mask's short image axis."""
    ys, xs = np.nonzero(instances == instance)
    if len(xs) < 20:
        return ()
    pts = np.stack([xs, ys], 1).astype(float)
    c = pts.mean(0)
    evals, evecs = np.linalg.eigh(np.cov((pts - c).T))
    minor = evecs[:, 0]  # short axis: the fingers close across it
    extent = np.ptp((pts - c) @ minor)
    theta = float(np.rad2deg(np.arctan2(minor[1], minor[0])))
    return (Grasp(float(c[0]), float(c[1]), float(extent * 1.1), float(max(extent * 0.4, 4.0)), theta),)


def make_grasp_scene(folder: Path, n_objects: int = 3, scene_id: str = "grasp-scene", **kw) -> Path:
    path = make_box_scene(folder, n_objects, scene_id, **kw)
    scene = load_scene(path)
    labels = load_labels(path, scene.camera)
    inst = scene.instances()
    objects = tuple(replace(o, grasps=hand_made_grasps(inst, o.instance)) for o in labels.objects)
    save_labels(path, replace(labels, objects=objects), scene.camera)
    return path
