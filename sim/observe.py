"""What the scene's camera sees *now*: the objects still on the table, at their current poses,
rendered as the generator rendered the scene (same view, light and table), without the arm or
the bin.

It is the input of a closed-loop plan — detect, order, grasp, execute, then look again — the
loop GVMRN's robot runs ("the robot repeats four steps … until it grabs the target object").
The rendering happens in a separate PyBullet client, so looking never touches the arm's
physics; rebuilding a generated scene there reproduces its saved images byte for byte.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from annotator import Camera, Scene, bbox_from_mask

from . import world
from .rebuild import object_spec, reset_to_table, scene_lighting, scene_view
from .render import render
from .scene_world import PreviewUnavailable, SceneWorld, is_generated


@dataclass(frozen=True)
class Snapshot:
    """A rendered view of the world, read like a ``Scene`` (``rgb()``, ``depth_m()``, …) so a
    model's ``predict`` takes it as it is. ``instances()`` holds labelled object ids."""

    id: str
    camera: Camera
    rgb_image: np.ndarray
    depth_image_mm: np.ndarray
    object_image: np.ndarray  # (H, W) labelled object id per pixel, 0 = table / background

    def rgb(self) -> np.ndarray:
        return self.rgb_image

    def depth_mm(self) -> np.ndarray:
        return self.depth_image_mm

    def depth_m(self) -> np.ndarray:
        return self.depth_image_mm.astype(np.float32) * np.float32(self.camera.depth_unit_m)

    def instances(self) -> np.ndarray:
        return self.object_image

    def boxes(self) -> dict[int, tuple[float, float, float, float]]:
        """Labelled object id → its visible box (objects the camera cannot see are left out)."""
        out = {}
        for object_id in np.unique(self.object_image):
            if object_id:
                out[int(object_id)] = bbox_from_mask(self.object_image == object_id)
        return out


def require_generated(scene: Scene) -> None:
    """Raise ``PreviewUnavailable``, saying why, unless ``scene`` can be rendered again."""
    if not is_generated(scene):
        raise PreviewUnavailable(
            f"scene {scene.id!r} was not made by the generator, so the simulated camera cannot "
            "look at it again (re-planning after each pick needs a generated scene)")


def observe(client: int, scene: Scene, scene_world: SceneWorld, object_ids: Iterable[int],
            name: str = "") -> Snapshot:
    """Render ``object_ids`` of ``scene_world`` where they are now, in the scene's camera.
    ``client`` is a PyBullet client of its own (it is reset). Only generated scenes can be
    rendered again; others raise ``PreviewUnavailable`` saying so."""
    require_generated(scene)
    reset_to_table(client, scene)
    entries = {int(e["instance"]): e for e in scene.objects}
    instance_of = {o.id: o.instance for o in scene_world.objects if o.instance is not None}
    object_of_body = {}
    for object_id in object_ids:
        entry = entries.get(instance_of.get(object_id, -1))
        if entry is None:
            continue
        _, spec, _ = object_spec(entry)
        now = world.body_pose(scene_world.client, scene_world.object(object_id).body)
        object_of_body[world.spawn_object(client, spec, now)] = object_id
    frame = render(client, scene_view(scene), scene_lighting(scene), object_of_body)
    return Snapshot(name or scene.id, scene.camera, frame.rgb, frame.depth_mm,
                    frame.instances)

