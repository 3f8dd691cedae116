"""Choosing the viewpoint of a scene: one that frames every object and shows each clearly.

An object is *barely visible* when it covers fewer than ``MIN_VISIBLE_PIXELS`` pixels or shows
less than a share of its unoccluded image area (30 % up to 8 objects). Viewpoints are drawn
until one shows every object; when none of ``CAMERA_TRIES`` does, the caller re-samples the
whole scene rather than label an object nobody could see.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import View, ViewRanges, sample_view
from .probes import aabb_corners
from .render import Frame, Lighting, render, sample_lighting, visible_fractions

MIN_VISIBLE_PIXELS = 200
MIN_VISIBLE_FRACTION = 0.3  # of the object's unoccluded image area (scenes of ≤ 8 objects)
MIN_VISIBLE_FRACTION_CROWDED = 0.15  # at 20 objects
CAMERA_TRIES = 5  # viewpoints tried before the layout itself is re-sampled
CAMERA_TRIES_CROWDED = 10  # for more than 8 objects (re-sampling a big pile costs more)


@dataclass(frozen=True)
class ChosenView:
    view: View
    lighting: Lighting
    frame: Frame  # the rendering from this view
    redraws: int  # viewpoints rejected before this one


def view_ranges(n_objects: int) -> ViewRanges:
    """Crowded scenes are seen from higher up, where neighbours hide less of each other."""
    if n_objects > 12:
        return ViewRanges(elevation_deg=(62.0, 80.0))
    if n_objects > 8:
        return ViewRanges(elevation_deg=(55.0, 80.0))
    return ViewRanges()


def min_visible_fraction(n_objects: int) -> float:
    """Share of its unoccluded image area every object must show: 30 % up to 8 objects, then
    down to 15 % at 20 — in a REGRAD-like pile of 20 some object is nearly always hidden that
    much, while still clearly visible (the 200 pixels hold for every scene)."""
    t = min(max((n_objects - 8) / 12.0, 0.0), 1.0)
    return MIN_VISIBLE_FRACTION + t * (MIN_VISIBLE_FRACTION_CROWDED - MIN_VISIBLE_FRACTION)


def choose_view(client: int, rng: np.random.Generator, bodies: list[int], target: np.ndarray
                ) -> ChosenView | None:
    """The first drawn viewpoint of ``target`` from which every body is clearly visible, with
    its rendering (instance k + 1 is ``bodies[k]``); None when no viewpoint tried is."""
    instance_of = {b: k + 1 for k, b in enumerate(bodies)}
    corners = np.concatenate([aabb_corners(client, b) for b in bodies])
    threshold = min_visible_fraction(len(bodies))
    for tries in range(CAMERA_TRIES if len(bodies) <= 8 else CAMERA_TRIES_CROWDED):
        view = sample_view(rng, target, view_ranges(len(bodies)), keep_in_view=corners)
        lighting = sample_lighting(rng)
        # The half-resolution occlusion test first, the full rendering only if it passes.
        fractions = visible_fractions(client, view, bodies)
        if any(fractions[b] < threshold for b in bodies):
            continue
        frame = render(client, view, lighting, instance_of)
        pixels = np.bincount(frame.instances.ravel(), minlength=len(bodies) + 1)[1:]
        if np.all(pixels >= MIN_VISIBLE_PIXELS):
            return ChosenView(view, lighting, frame, tries)
    return None
