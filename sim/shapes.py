"""Procedural shapes as unions of convex primitives (boxes, cylinders, spheres).

Bullet handles concave *dynamic* bodies only as compounds of convex parts, so every procedural
shape — a bowl, a mug, a tray — is built from primitives. The same parts give the collision
compound (exact primitive shapes) and, through trimesh, the visual mesh, so what is rendered is
what collides. Dimensions are metres; each part's pose is in the shape's frame (z up, the
object's resting side down).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

PART_KINDS = ("box", "cylinder", "sphere")
MESH_VERSION = 1  # bump when the meshes built from the same parameters change (cache key)
CYLINDER_SECTIONS = 32  # facets of a visual cylinder: ≤ 0.5 % off Bullet's exact one


@dataclass(frozen=True)
class Part:
    """One convex primitive. ``size`` is half extents (box), (radius, length) (cylinder along
    its z axis) or (radius,) (sphere)."""

    kind: str
    size: tuple[float, ...]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def scaled(self, s: float) -> "Part":
        return Part(self.kind, tuple(v * s for v in self.size),
                    tuple(v * s for v in self.position), self.quaternion_xyzw)

    def moved(self, offset: Sequence[float]) -> "Part":
        position = tuple(float(a + b) for a, b in zip(self.position, offset))
        return Part(self.kind, self.size, position, self.quaternion_xyzw)

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return 8.0 * self.size[0] * self.size[1] * self.size[2]
        if self.kind == "cylinder":
            return math.pi * self.size[0] ** 2 * self.size[1]
        return 4.0 / 3.0 * math.pi * self.size[0] ** 3


def _quat_from_euler(rx: float = 0.0, ry: float = 0.0, rz: float = 0.0) -> tuple[float, ...]:
    return tuple(float(v) for v in Rotation.from_euler("xyz", [rx, ry, rz]).as_quat())


# -- shapes (pure functions of their parameters) --------------------------------------------
def box(x: float, y: float, z: float) -> tuple[Part, ...]:
    """A cuboid resting on its x–y face (boxes, books, planks, blocks)."""
    return (Part("box", (x / 2, y / 2, z / 2)),)


def cylinder(radius: float, height: float) -> tuple[Part, ...]:
    return (Part("cylinder", (radius, height)),)


def sphere(radius: float) -> tuple[Part, ...]:
    return (Part("sphere", (radius,)),)


def bottle(radius: float, height: float, neck_radius: float, neck_height: float
           ) -> tuple[Part, ...]:
    """Body cylinder with a narrower neck on top; the frame origin is at the body's centre."""
    return (Part("cylinder", (radius, height)),
            Part("cylinder", (neck_radius, neck_height), (0.0, 0.0, (height + neck_height) / 2)))


def _ring(radius: float, height: float, thickness: float, segments: int, bottom: float,
          tilt: float = 0.0) -> tuple[Part, ...]:
    """A wall of ``segments`` slabs standing on a circle of ``radius`` from z = ``bottom``,
    leaning outwards by ``tilt`` radians."""
    # Size the slabs for the rim's widest circle so neighbours overlap instead of leaving gaps.
    outer = radius + thickness + math.sin(tilt) * height
    chord = 2 * outer * math.tan(math.pi / segments)
    r = radius + thickness / 2 + math.sin(tilt) * height / 2
    z = bottom + math.cos(tilt) * height / 2
    parts = []
    for k in range(segments):
        a = 2 * math.pi * k / segments
        # Extrinsic x-y-z Euler: lean about y first, then turn to the slab's place on the ring.
        parts.append(Part("box", (thickness / 2, chord / 2, height / 2),
                          (r * math.cos(a), r * math.sin(a), z), _quat_from_euler(0.0, tilt, a)))
    return tuple(parts)


def bowl(radius: float, height: float, wall: float, flare_deg: float = 30.0,
         segments: int = 12) -> tuple[Part, ...]:
    """A bowl: a base disc and a ring of outward-leaning wall slabs; ``radius`` is the rim's."""
    tilt = math.radians(flare_deg)
    base_r = radius - math.sin(tilt) * height - wall
    base = Part("cylinder", (base_r + wall, wall))
    return (base,) + _ring(base_r, height, wall, segments, bottom=-wall / 2, tilt=tilt)


def plate(radius: float, thickness: float, rim_height: float, segments: int = 12
          ) -> tuple[Part, ...]:
    """A flat disc with a low, strongly flared rim: flat enough to stack on and to bridge gaps."""
    return bowl(radius, rim_height, thickness, flare_deg=65.0, segments=segments)


def tray(x: float, y: float, height: float, wall: float) -> tuple[Part, ...]:
    """A rectangular tray: a floor and four walls."""
    floor = Part("box", (x / 2, y / 2, wall / 2))
    zc = height / 2 - wall / 2
    walls = (
        Part("box", (wall / 2, y / 2, height / 2), (x / 2 - wall / 2, 0.0, zc)),
        Part("box", (wall / 2, y / 2, height / 2), (-x / 2 + wall / 2, 0.0, zc)),
        Part("box", (x / 2 - wall, wall / 2, height / 2), (0.0, y / 2 - wall / 2, zc)),
        Part("box", (x / 2 - wall, wall / 2, height / 2), (0.0, -y / 2 + wall / 2, zc)),
    )
    return (floor,) + walls


def mug(radius: float, height: float, wall: float, segments: int = 12) -> tuple[Part, ...]:
    """A cup with a vertical wall and a square handle on the +x side; ``radius`` is outer."""
    base = Part("cylinder", (radius, wall))
    walls = _ring(radius - wall, height, wall, segments, bottom=-wall / 2)
    reach = 0.35 * radius  # how far the handle stands off the wall
    top, low = 0.8 * height - wall, 0.2 * height
    handle = (
        Part("box", (reach / 2, wall / 2, wall / 2), (radius + reach / 2, 0.0, top)),
        Part("box", (reach / 2, wall / 2, wall / 2), (radius + reach / 2, 0.0, low)),
        Part("box", (wall / 2, wall / 2, (top - low) / 2 + wall / 2),
             (radius + reach, 0.0, (top + low) / 2)),
    )
    return (base,) + walls + handle


SHAPES: dict[str, Callable[..., tuple[Part, ...]]] = {
    "box": box, "cylinder": cylinder, "sphere": sphere, "bottle": bottle, "plate": plate,
    "tray": tray, "bowl": bowl, "mug": mug,
}


def shape_parts(shape: str, params: dict[str, float]) -> tuple[Part, ...]:
    """The parts of procedural shape ``shape`` with keyword ``params``."""
    try:
        build = SHAPES[shape]
    except KeyError:
        raise ValueError(f"unknown procedural shape {shape!r}; known: {sorted(SHAPES)}") from None
    return build(**params)


# -- mass properties and meshes ---------------------------------------------------------------
def parts_volume(parts: Sequence[Part]) -> float:
    return float(sum(p.volume for p in parts))


def parts_center_of_mass(parts: Sequence[Part]) -> np.ndarray:
    """Volume-weighted centre of the parts (overlaps are counted twice; they are small)."""
    vols = np.array([p.volume for p in parts])
    centres = np.array([p.position for p in parts], dtype=float)
    return (vols[:, None] * centres).sum(axis=0) / vols.sum()


def part_mesh(part: Part) -> trimesh.Trimesh:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(part.quaternion_xyzw).as_matrix()
    T[:3, 3] = part.position
    if part.kind == "box":
        mesh = trimesh.creation.box(extents=[2 * v for v in part.size])
    elif part.kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=part.size[0], height=part.size[1],
                                         sections=CYLINDER_SECTIONS)
    elif part.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=part.size[0])
    else:
        raise ValueError(f"unknown part kind {part.kind!r}; known: {PART_KINDS}")
    mesh.apply_transform(T)
    return mesh


def parts_mesh(parts: Sequence[Part]) -> trimesh.Trimesh:
    """One visual mesh of all parts, with unshared vertices so each face is shaded flat."""
    mesh = trimesh.util.concatenate([part_mesh(p) for p in parts])
    mesh.unmerge_vertices()
    return mesh
