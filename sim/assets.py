"""Asset descriptions → PyBullet collision and visual shapes, with their mass properties.

An asset is a small JSON-able dict, stored in scene.json so a scene can be rebuilt:

- ``{"kind": "procedural", "shape": "bowl", "params": {...}}`` — a union of primitives from
  :mod:`sim.shapes`; collision is the exact primitive compound, visual the same parts as a mesh.
- ``{"kind": "pybullet_data", "visual": "duck.obj", "collision": "duck_vhacd.obj",
  "mesh_scale": [sx, sy, sz], "rpy": [r, p, y]}`` — meshes shipped in ``pybullet_data`` (paths
  relative to it). A multi-object OBJ loads as a compound of convex hulls, which is how the VHACD
  files there are meant to be used; ``"collision": "bounding_box"`` collides as the visual
  mesh's bounding box instead (the lego brick's 83 tiny hulls make Bullet unstable).
  ``rpy`` turns the mesh so that its resting side is down.

Every body's link frame sits at its centre of mass (PyBullet reports and sets the inertial
frame's pose; keeping the two equal means recorded poses are the poses we set).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
import pybullet_data
import trimesh
from scipy.spatial.transform import Rotation

from .mesh_cache import cached_obj
from .shapes import (MESH_VERSION, Part, parts_center_of_mass, parts_mesh, parts_volume,
                     shape_parts)

_PART_TYPES = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE}
BOUNDING_BOX = "bounding_box"  # a pybullet_data asset's "collision" that uses a box


@dataclass(frozen=True)
class BodyShapes:
    collision: int
    visual: int


def data_path(rel: str) -> Path:
    return Path(pybullet_data.getDataPath()) / rel


# -- geometry ------------------------------------------------------------------------------
def procedural_parts(asset: dict[str, Any], scale: float) -> tuple[Part, ...]:
    """The asset's parts at ``scale``, moved so that the centre of mass is the origin."""
    parts = tuple(q.scaled(scale) for q in shape_parts(asset["shape"], asset["params"]))
    com = parts_center_of_mass(parts)
    return tuple(q.moved(-com) for q in parts)


@lru_cache(maxsize=None)
def _load_mesh(rel: str) -> trimesh.Trimesh:
    return trimesh.load(data_path(rel), force="mesh", process=False)


def _mesh_mass_properties(asset: dict[str, Any]) -> tuple[tuple[float, ...], float]:
    """(centre of mass, volume) of a pybullet_data asset's collision geometry in the mesh's own
    unscaled frame."""
    if asset["collision"] == BOUNDING_BOX:
        bounds = _load_mesh(asset["visual"]).bounds
        return tuple(float(v) for v in bounds.mean(axis=0)), float(np.prod(bounds[1] - bounds[0]))
    mesh = _load_mesh(asset["collision"])
    if mesh.is_watertight and mesh.volume > 0:
        return tuple(float(v) for v in mesh.center_mass), float(mesh.volume)
    return tuple(float(v) for v in mesh.bounds.mean(axis=0)), float(mesh.convex_hull.volume)


def _mesh_frame(asset: dict[str, Any], scale: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """(frame position, frame quaternion, mesh scale) placing the mesh's centre of mass at the
    link origin."""
    mesh_scale = np.asarray(asset["mesh_scale"], dtype=float) * scale
    com, _ = _mesh_mass_properties(asset)
    rot = Rotation.from_euler("xyz", asset.get("rpy", (0.0, 0.0, 0.0)))
    position = -rot.apply(mesh_scale * np.asarray(com))
    return position, rot.as_quat(), mesh_scale.tolist()


def asset_volume(asset: dict[str, Any], scale: float) -> float:
    """Solid volume in m³ (used for the mass)."""
    if asset["kind"] == "procedural":
        return parts_volume(procedural_parts(asset, scale))
    _, volume = _mesh_mass_properties(asset)
    return volume * float(np.prod(np.asarray(asset["mesh_scale"], dtype=float) * scale))


# -- PyBullet shapes --------------------------------------------------------------------------
def create_shapes(client: int, asset: dict[str, Any], scale: float,
                  rgba: tuple[float, float, float, float]) -> BodyShapes:
    if asset["kind"] == "procedural":
        return _procedural_shapes(client, asset, scale, rgba)
    if asset["kind"] == "pybullet_data":
        return _mesh_shapes(client, asset, scale, rgba)
    raise ValueError(f"unknown asset kind {asset['kind']!r}")


def _procedural_shapes(client: int, asset: dict[str, Any], scale: float,
                       rgba: tuple[float, float, float, float]) -> BodyShapes:
    parts = procedural_parts(asset, scale)
    collision = p.createCollisionShapeArray(
        shapeTypes=[_PART_TYPES[q.kind] for q in parts],
        halfExtents=[list(q.size) if q.kind == "box" else [0, 0, 0] for q in parts],
        radii=[q.size[0] if q.kind != "box" else 0.0 for q in parts],
        lengths=[q.size[1] if q.kind == "cylinder" else 0.0 for q in parts],
        collisionFramePositions=[list(q.position) for q in parts],
        collisionFrameOrientations=[list(q.quaternion_xyzw) for q in parts],
        physicsClientId=client)
    nominal = shape_parts(asset["shape"], asset["params"])
    key = {"params": asset["params"], "mesh_version": MESH_VERSION}
    obj = cached_obj(asset["shape"], key, lambda: parts_mesh(nominal))
    com = parts_center_of_mass(nominal) * scale  # uniform scaling scales the centre of mass
    visual = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), meshScale=[scale] * 3,
                                 visualFramePosition=(-com).tolist(), rgbaColor=list(rgba),
                                 physicsClientId=client)
    return BodyShapes(collision, visual)


def _mesh_shapes(client: int, asset: dict[str, Any], scale: float,
                 rgba: tuple[float, float, float, float]) -> BodyShapes:
    position, quat, mesh_scale = _mesh_frame(asset, scale)
    if asset["collision"] == BOUNDING_BOX:
        bounds = _load_mesh(asset["visual"]).bounds
        # The box is centred on the bounds centre, which is the centre of mass: frame = rotation.
        collision = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=((bounds[1] - bounds[0]) / 2 * mesh_scale).tolist(),
            collisionFrameOrientation=quat.tolist(), physicsClientId=client)
    else:
        collision = p.createCollisionShape(
            p.GEOM_MESH, fileName=str(data_path(asset["collision"])), meshScale=mesh_scale,
            collisionFramePosition=position.tolist(), collisionFrameOrientation=quat.tolist(),
            physicsClientId=client)
    visual = p.createVisualShape(
        p.GEOM_MESH, fileName=str(data_path(asset["visual"])), meshScale=mesh_scale,
        visualFramePosition=position.tolist(), visualFrameOrientation=quat.tolist(),
        rgbaColor=list(rgba), physicsClientId=client)
    return BodyShapes(collision, visual)


# -- meshes in the body frame (ground-truth shapes) ------------------------------------------
def body_meshes(asset: dict[str, Any], scale: float) -> list[trimesh.Trimesh]:
    """The solid geometry of an asset in its body frame (origin at the centre of mass) as
    convex pieces: the procedural parts, or the convex hulls of a pybullet_data collision file
    (the VHACD decomposition; the visual mesh's hull for a bounding-box collider)."""
    from .shapes import part_mesh

    if asset["kind"] == "procedural":
        return [part_mesh(q) for q in procedural_parts(asset, scale)]
    if asset["kind"] != "pybullet_data":
        raise ValueError(f"unknown asset kind {asset['kind']!r}")
    position, quat, mesh_scale = _mesh_frame(asset, scale)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat).as_matrix()
    T[:3, 3] = position
    out = []
    for piece in _convex_pieces(asset["visual"] if asset["collision"] == BOUNDING_BOX
                                else asset["collision"]):
        m = piece.copy()
        m.apply_scale(mesh_scale)
        m.apply_transform(T)
        out.append(m)
    return out


@lru_cache(maxsize=None)
def _convex_pieces(rel: str) -> tuple[trimesh.Trimesh, ...]:
    """Convex hulls of the connected pieces of a shipped mesh (unscaled, its own frame)."""
    mesh = _load_mesh(rel)
    pieces = mesh.split(only_watertight=False) if len(mesh.faces) < 200_000 else [mesh]
    return tuple(p.convex_hull for p in pieces if len(p.vertices) >= 4) or (mesh.convex_hull,)
