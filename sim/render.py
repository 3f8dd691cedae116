"""Rendering RGB, metric depth and instance masks with PyBullet's CPU TinyRenderer.

Deterministic (no GPU, no OpenGL context), so the same world and view give the same bytes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from .camera import View, project
from .probes import aabb_corners

FAR_AWAY = (0.0, 0.0, -50.0)  # where bodies are parked while others are rendered alone


@dataclass(frozen=True)
class Lighting:
    direction: tuple[float, float, float]
    color: tuple[float, float, float]
    ambient: float
    diffuse: float
    specular: float
    shadow: bool = True


@dataclass(frozen=True)
class Frame:
    """One rendering. ``instances`` maps each pixel to an instance id (0 = table/background);
    ``depth_mm`` is planar depth in millimetres, 0 where nothing was hit."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    instances: np.ndarray


def sample_lighting(rng: np.random.Generator) -> Lighting:
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    elevation = rng.uniform(math.radians(35.0), math.radians(85.0))
    direction = (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                 math.sin(elevation))
    tint = np.clip(1.0 + rng.uniform(-0.12, 0.12, size=3), 0.0, 1.0)
    return Lighting(tuple(round(v, 5) for v in direction), tuple(round(float(v), 4) for v in tint),
                    ambient=round(float(rng.uniform(0.45, 0.7)), 4),
                    diffuse=round(float(rng.uniform(0.35, 0.6)), 4),
                    specular=round(float(rng.uniform(0.0, 0.25)), 4))


def _camera_image(client: int, view: View, lighting: Lighting | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    kwargs = {}
    if lighting is not None:
        kwargs = dict(lightDirection=list(lighting.direction), lightColor=list(lighting.color),
                      lightAmbientCoeff=lighting.ambient, lightDiffuseCoeff=lighting.diffuse,
                      lightSpecularCoeff=lighting.specular, shadow=int(lighting.shadow))
    _, _, rgba, depth, seg = p.getCameraImage(
        view.width, view.height, view.view_matrix(), view.projection_matrix(),
        renderer=p.ER_TINY_RENDERER, physicsClientId=client, **kwargs)
    shape = (view.height, view.width)
    return (np.reshape(rgba, shape + (4,)).astype(np.uint8), np.reshape(depth, shape),
            np.reshape(seg, shape).astype(np.int64))


def instance_image(seg: np.ndarray, instance_of_body: dict[int, int]) -> np.ndarray:
    """Body ids → instance ids (uint16); anything not listed (table, background) → 0."""
    lut = np.zeros(max(instance_of_body, default=0) + 2, dtype=np.uint16)
    for body, inst in instance_of_body.items():
        lut[body] = inst
    ids = np.where((seg >= 0) & (seg < len(lut)), seg, len(lut) - 1)
    return lut[ids]


def render(client: int, view: View, lighting: Lighting | None,
           instance_of_body: dict[int, int]) -> Frame:
    rgba, buffer, seg = _camera_image(client, view, lighting)
    z = view.metric_depth(buffer)
    hit = seg >= 0  # −1: the ray hit nothing (beyond the table), so there is no depth reading
    depth_mm = np.where(hit, np.clip(np.round(z * 1000.0), 0, 65535), 0).astype(np.uint16)
    return Frame(np.ascontiguousarray(rgba[..., :3]), depth_mm,
                 instance_image(seg, instance_of_body))


def _image_boxes(client: int, view: View, bodies: list[int]) -> np.ndarray:
    """(N, 4) image rectangles [u0, v0, u1, v1] around the projected bounding boxes."""
    out = []
    for b in bodies:
        uv, _ = project(view, aabb_corners(client, b))
        out.append(np.r_[uv.min(axis=0), uv.max(axis=0)])
    return np.array(out)


def _non_overlapping_groups(overlaps: np.ndarray) -> list[list[int]]:
    """Greedy colouring: groups of indices whose image boxes do not overlap each other."""
    groups: list[list[int]] = []
    for k in range(len(overlaps)):
        for group in groups:
            if not overlaps[k, group].any():
                group.append(k)
                break
        else:
            groups.append([k])
    return groups


def visible_fractions(client: int, view: View, bodies: list[int], scale: int = 2
                      ) -> dict[int, float]:
    """Fraction of each body's unoccluded image area that is visible with all bodies present,
    from segmentation renders at 1/``scale`` resolution. Unoccluded areas come from renders
    with the other bodies parked out of view; bodies whose projected boxes do not overlap share
    one such render (they cannot hide each other), and a body overlapping none is fully
    visible. The world is restored exactly afterwards."""
    small = View(view.T_world_camera, view.fov_deg, view.width // scale, view.height // scale,
                 view.near, view.far)
    _, _, seg = _camera_image(client, small, None)
    visible = {b: int(np.count_nonzero(seg == b)) for b in bodies}
    boxes = _image_boxes(client, view, bodies)
    overlaps = ((boxes[:, None, 0] < boxes[None, :, 2]) & (boxes[None, :, 0] < boxes[:, None, 2])
                & (boxes[:, None, 1] < boxes[None, :, 3]) & (boxes[None, :, 1] < boxes[:, None, 3]))
    np.fill_diagonal(overlaps, False)
    out = {b: 1.0 for k, b in enumerate(bodies) if not overlaps[k].any()}
    hidden = [k for k, b in enumerate(bodies) if b not in out]
    state = p.saveState(physicsClientId=client)
    try:
        for group in _non_overlapping_groups(overlaps[np.ix_(hidden, hidden)]):
            members = {bodies[hidden[k]] for k in group}
            p.restoreState(state, physicsClientId=client)
            for other in bodies:
                if other not in members:
                    p.resetBasePositionAndOrientation(other, FAR_AWAY, (0, 0, 0, 1),
                                                      physicsClientId=client)
            _, _, alone = _camera_image(client, small, None)
            for b in members:
                area = int(np.count_nonzero(alone == b))
                out[b] = visible[b] / area if area else 0.0
    finally:
        p.restoreState(state, physicsClientId=client)
        p.removeState(state, physicsClientId=client)
    return out
