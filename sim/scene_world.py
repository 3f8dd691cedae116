"""The PyBullet world of a scene, for the arm: its objects with their labelled ids, a mesh of
each (for the app to draw) and the points a grasp is planned on.

- Scenes made by our generator are rebuilt exactly (``sim.rebuild``): same assets and poses.
- Any other scene with depth and an instance mask (captured, imported, hand-made) gets one
  convex body per object: the convex hull of the object's back-projected points, filled down to
  the object's lowest observed point (the camera sees tops and fronts, not bottoms), shrunk by
  2 mm so that touching neighbours do not start interpenetrating, on the table plane z = 0.
  The points are placed in the world with the camera's ``T_world_camera``.
- A scene without depth (or without instances) cannot be previewed: ``PreviewUnavailable``
  says why.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import pybullet as p
import trimesh
from scipy.spatial.transform import Rotation

from annotator import Labels, Scene, depth_to_points_world, object_points

from . import world
from .assets import _load_mesh, _mesh_frame, procedural_parts
from .rebuild import object_spec, reset_to_table
from .shapes import parts_mesh

GENERATOR_NAME = "stacklens.sim"
HULL_DENSITY = 300.0  # kg/m³ for bodies made from points (the catalog's typical density)
HULL_SHRINK_M = 0.002
MASS_RANGE_KG = (0.02, 1.0)
HULL_SETTLE_S = 1.5
MIN_POINTS = 12
SURFACE_SAMPLES = 1500


def _surface_samples(mesh: trimesh.Trimesh, count: int) -> np.ndarray:
    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
    return np.concatenate([np.asarray(pts), mesh.vertices])


class PreviewUnavailable(Exception):
    """The scene cannot become a simulated world; the message says why, naming the scene."""


@dataclass
class SceneObject:
    id: int  # the labelled object id
    category: str
    body: int
    mesh: trimesh.Trimesh  # in the body frame (for drawing)
    color: tuple[float, float, float, float]
    instance: int | None = None  # the generator's instance id (rebuilt scenes)


@dataclass
class SceneWorld:
    client: int
    table: int
    objects: list[SceneObject]
    origin: str  # "rebuilt" or "observed points"
    observed: dict[int, np.ndarray] = field(default_factory=dict)  # object id → world points

    def object(self, object_id: int) -> SceneObject:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(object_id)

    def body_of(self) -> dict[int, int]:
        return {o.id: o.body for o in self.objects}

    def surface_points(self, object_id: int) -> np.ndarray:
        """The object's points in the world *now*: its mesh vertices at the body's pose."""
        obj = self.object(object_id)
        pos, quat = p.getBasePositionAndOrientation(obj.body, physicsClientId=self.client)
        return Rotation.from_quat(quat).apply(obj.mesh.vertices) + np.asarray(pos)

    def surface_samples(self, object_id: int, count: int = SURFACE_SAMPLES) -> np.ndarray:
        """Points spread evenly over the object's surface (the same ones on every call), in
        the world *now*: a box's 8 corners say little about where a finger can go."""
        obj = self.object(object_id)
        local = _surface_samples(obj.mesh, count)
        pos, quat = p.getBasePositionAndOrientation(obj.body, physicsClientId=self.client)
        return Rotation.from_quat(quat).apply(local) + np.asarray(pos)


def is_generated(scene: Scene) -> bool:
    """Whether the scene records its objects' assets and poses (our generator's output)."""
    return (scene.generator.get("name") == GENERATOR_NAME and bool(scene.objects)
            and all("pose" in o and "asset" in o for o in scene.objects))


def build_world(client: int, scene: Scene, labels: Labels) -> SceneWorld:
    """Reset ``client`` to the world of ``scene``; objects keep their labelled ids."""
    observed = observed_points(scene, labels) if scene.image_path("depth") is not None \
        and scene.image_path("depth").exists() else {}
    if is_generated(scene):
        return _rebuilt(client, scene, labels, observed)
    if scene.image_path("depth") is None or not scene.image_path("depth").exists():
        raise PreviewUnavailable(
            f"scene {scene.id!r} has no depth image, so its objects have no 3D shape to "
            "simulate (the arm preview needs depth.png)")
    if not observed:
        raise PreviewUnavailable(
            f"scene {scene.id!r} has no instance mask (instances.png) matching its labelled "
            "objects, so their points cannot be told apart")
    return _from_points(client, scene, labels, observed)


def observed_points(scene: Scene, labels: Labels) -> dict[int, np.ndarray]:
    """Labelled object id → its back-projected points in the world (objects with fewer than
    ``MIN_POINTS`` points are left out)."""
    instances = scene.instances()
    if instances is None:
        return {}
    points, flat = depth_to_points_world(scene.depth_m(), scene.camera)
    by_instance = object_points(points, flat, instances)
    out = {}
    for obj in labels.objects:
        pts = by_instance.get(obj.instance) if obj.instance is not None else None
        if pts is not None and len(pts) >= MIN_POINTS:
            out[obj.id] = np.asarray(pts, dtype=np.float64)
    return out


# -- generated scenes ----------------------------------------------------------------------------
def _rebuilt(client: int, scene: Scene, labels: Labels, observed: dict[int, np.ndarray]
             ) -> SceneWorld:
    table = reset_to_table(client, scene)
    by_instance = {int(e["instance"]): e for e in scene.objects}
    objects = []
    for obj in labels.objects:
        entry = by_instance.get(obj.instance) if obj.instance is not None else None
        if entry is None:
            continue  # a labelled object the generator did not make: nothing to simulate
        _, spec, pose = object_spec(entry)
        body = world.spawn_object(client, spec, pose)
        objects.append(SceneObject(obj.id, obj.category, body, asset_mesh(spec.asset, spec.scale),
                                   tuple(spec.color_rgba), obj.instance))
    return SceneWorld(client, table, objects, "rebuilt", observed)


def asset_mesh(asset: dict, scale: float) -> trimesh.Trimesh:
    """The visual mesh of a catalog asset in its body frame (centre of mass at the origin)."""
    return _asset_mesh(json.dumps(asset, sort_keys=True), scale).copy()


@lru_cache(maxsize=256)
def _asset_mesh(asset_json: str, scale: float) -> trimesh.Trimesh:
    asset = json.loads(asset_json)
    if asset["kind"] == "procedural":
        return parts_mesh(procedural_parts(asset, scale))
    position, quat, mesh_scale = _mesh_frame(asset, scale)
    mesh = _load_mesh(asset["visual"]).copy()
    mesh.vertices = mesh.vertices * np.asarray(mesh_scale)  # anisotropic stretch
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat).as_matrix()
    T[:3, 3] = position
    mesh.apply_transform(T)
    return mesh


# -- scenes from points --------------------------------------------------------------------------
def hull_mesh(points: np.ndarray, shrink: float = HULL_SHRINK_M) -> trimesh.Trimesh | None:
    """Convex hull of ``points`` filled down to their lowest (2nd percentile) height, shrunk by
    ``shrink`` towards its centre; None when the points span no volume."""
    pts = np.asarray(points, dtype=np.float64)
    floor = float(np.quantile(pts[:, 2], 0.02))
    pts = pts[pts[:, 2] >= floor - 1e-6]
    dropped = pts.copy()
    dropped[:, 2] = floor
    try:
        hull = trimesh.convex.convex_hull(np.concatenate([pts, dropped]))
    except Exception:
        return None
    if hull.volume <= 1e-7:
        return None
    centre = hull.vertices.mean(axis=0)
    size = np.linalg.norm(hull.vertices - centre, axis=1, keepdims=True)
    hull.vertices = centre + (hull.vertices - centre) * np.clip(1 - shrink / np.maximum(size, 1e-9),
                                                                0.5, 1.0)
    return hull


def _from_points(client: int, scene: Scene, labels: Labels, observed: dict[int, np.ndarray]
                 ) -> SceneWorld:
    table = world.reset_world(client)
    objects = []
    for obj in labels.objects:
        pts = observed.get(obj.id)
        hull = hull_mesh(pts) if pts is not None else None
        if hull is None:
            continue
        com = np.asarray(hull.center_mass if hull.is_watertight else hull.vertices.mean(axis=0))
        local = hull.copy()
        local.apply_translation(-com)
        colors = _mean_color(scene, obj)
        collision = p.createCollisionShape(p.GEOM_MESH, vertices=local.vertices.tolist(),
                                           physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_MESH, vertices=local.vertices.tolist(),
                                     indices=local.faces.reshape(-1).tolist(), rgbaColor=colors,
                                     physicsClientId=client)
        mass = float(np.clip(HULL_DENSITY * abs(local.volume), *MASS_RANGE_KG))
        body = p.createMultiBody(mass, collision, visual, basePosition=com.tolist(),
                                 useMaximalCoordinates=True, physicsClientId=client)
        p.changeDynamics(body, -1, lateralFriction=0.8, rollingFriction=2e-3, restitution=0.0,
                         frictionAnchor=world.FRICTION_ANCHOR,
                         activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING,
                         physicsClientId=client)
        objects.append(SceneObject(obj.id, obj.category, body, local, tuple(colors)))
    if not objects:
        raise PreviewUnavailable(f"scene {scene.id!r}: no labelled object has enough depth "
                                 f"points (≥ {MIN_POINTS}) to make a body from")
    # Bodies from points rest only approximately: let them find their contacts first.
    world.settle(client, [o.body for o in objects], max_seconds=HULL_SETTLE_S)
    return SceneWorld(client, table, objects, "observed points", observed)


def _mean_color(scene: Scene, obj) -> list[float]:
    try:
        rgb = scene.rgb()
        inst = scene.instances()
        mask = inst == obj.instance if inst is not None else None
        if mask is not None and mask.any():
            return [*(rgb[mask].mean(axis=0) / 255.0).tolist(), 1.0]
    except Exception:
        pass
    return [0.6, 0.6, 0.6, 1.0]
