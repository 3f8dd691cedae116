"""Rebuild the PyBullet world of a generated scene from its scene.json.

Every object entry records its asset, scale, colour, mass, friction and settled world pose, and
the generator block records the table, the view and the light, so the world — and its
rendering — can be reproduced exactly (same PyBullet build).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from annotator import Scene

from . import world
from .camera import View
from .catalog import ObjectSpec
from .render import Lighting
from .world import Pose


def object_spec(entry: dict[str, Any]) -> tuple[int, ObjectSpec, Pose]:
    """(instance, spec, settled pose) of one scene.json ``objects`` entry."""
    return int(entry["instance"]), ObjectSpec.from_dict(entry), Pose.from_dict(entry["pose"])


def rebuild_world(client: int, scene: Scene | dict[str, Any]) -> dict[int, int]:
    """Reset ``client`` to the scene's world; returns instance id → body id."""
    _, objects = _parts(scene)
    reset_to_table(client, scene)
    bodies = {}
    for entry in objects:
        instance, spec, pose = object_spec(entry)
        bodies[instance] = world.spawn_object(client, spec, pose)
    return bodies


def reset_to_table(client: int, scene: Scene | dict[str, Any]) -> int:
    """Reset ``client`` to an empty world with the scene's table (its recorded colour);
    returns the table's body id."""
    generator, _ = _parts(scene)
    rgba = generator.get("table", {}).get("color_rgba")
    return world.reset_world(client, tuple(rgba)) if rgba else world.reset_world(client)


def scene_view(scene: Scene) -> View:
    """The view the scene was rendered with (its camera plus the recorded field of view)."""
    view = scene.generator.get("view", {})
    cam = scene.camera
    return View(np.asarray(cam.T_world_camera, dtype=float), float(view["fov_deg"]), cam.width,
                cam.height, float(view.get("near", 0.05)), float(view.get("far", 4.0)))


def scene_lighting(scene: Scene) -> Lighting:
    light = scene.generator["lighting"]
    return Lighting(tuple(light["direction"]), tuple(light["color"]), light["ambient"],
                    light["diffuse"], light["specular"], bool(light.get("shadow", True)))


def _parts(scene: Scene | dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    if isinstance(scene, Scene):
        return scene.generator, scene.objects
    return scene.get("generator", {}), scene.get("objects", [])
