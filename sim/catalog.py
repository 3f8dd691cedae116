"""The object catalog: categories, their concrete asset variants and the train/val/test split.

Each variant (a fixed set of shape proportions, a stretched pybullet_data mesh or one
``random_urdfs`` folder) belongs to exactly one split, so a model can be tested on shapes it
never saw. Per object, only a uniform scale, a colour and a resting pose are drawn at random.
``random_urdfs`` follows the public kuka diverse-object benchmark: folders ending in 0 are test;
we take folders ending in 5 as val and the rest as train.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .assets import BOUNDING_BOX, asset_volume

SPLITS = ("train", "val", "test")
MASS_RANGE_KG = (0.02, 1.0)  # keeps mass ratios in a range Bullet's solver stacks well
# Rolling resistance of a table cloth: without it a can that tips over rolls off the table;
# (spinning friction is left at 0: it makes resting stacks jitter in Bullet).
ROLLING_FRICTION = 2e-3


@dataclass(frozen=True)
class Variant:
    name: str
    split: str
    asset: dict[str, Any] = field(hash=False, compare=False)


@dataclass(frozen=True)
class RestPose:
    """An orientation the object is placed in before a random yaw (extrinsic x-y-z radians).
    ``flat_top``: something can be stacked on (or put into) it in this pose."""

    name: str
    rpy: tuple[float, float, float]
    flat_top: bool
    weight: float = 1.0
    rolls: bool = False  # a ball: it would roll off anything but a container


HALF_PI = math.pi / 2
UPRIGHT = RestPose("upright", (0.0, 0.0, 0.0), flat_top=True)
UPRIGHT_UNEVEN = RestPose("upright", (0.0, 0.0, 0.0), flat_top=False)  # mug, duck, teddy, toy
ON_SIDE = RestPose("on_side", (HALF_PI, 0.0, 0.0), flat_top=True, weight=0.25)
LYING_SOMETIMES = RestPose("lying", (HALF_PI, 0.0, 0.0), flat_top=False, weight=0.4)
LYING_MOSTLY = RestPose("lying", (HALF_PI, 0.0, 0.0), flat_top=False, weight=2.0)
BALL = RestPose("upright", (0.0, 0.0, 0.0), flat_top=False, rolls=True)


@dataclass(frozen=True)
class Category:
    """``bridge``: long and flat enough to span two supporters; ``lean``: a plank-like box that
    can lean on one; ``container``: things can be put into it (bowl, tray, plate); ``base``:
    wide and flat, a good first object of a pile."""

    name: str
    variants: tuple[Variant, ...]
    scale: tuple[float, float]
    palette: tuple[tuple[float, float, float], ...]
    density: float  # kg/m³ of the solid volume
    poses: tuple[RestPose, ...] = (UPRIGHT,)
    bridge: bool = False
    lean: bool = False
    container: bool = False
    base: bool = False
    friction: float = 0.8
    rolling_friction: float = ROLLING_FRICTION
    weight: float = 1.0  # how often it is drawn

    def variants_in(self, split: str) -> tuple[Variant, ...]:
        return tuple(v for v in self.variants if v.split == split)


@dataclass(frozen=True)
class ObjectSpec:
    """One concrete object: everything needed to build it again (see scene.json ``objects``)."""

    category: str
    variant: str
    asset: dict[str, Any] = field(hash=False, compare=False)
    scale: float = 1.0
    color_rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    mass: float = 0.1
    friction: float = 0.8
    rolling_friction: float = 0.0
    rest_pose: str = "upright"

    def to_dict(self) -> dict[str, Any]:
        return {"category": self.category, "variant": self.variant, "asset": self.asset,
                "scale": self.scale, "color_rgba": list(self.color_rgba), "mass": self.mass,
                "friction": self.friction, "rolling_friction": self.rolling_friction,
                "rest_pose": self.rest_pose}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ObjectSpec":
        return cls(d["category"], d.get("variant", ""), d["asset"], float(d["scale"]),
                   tuple(float(c) for c in d["color_rgba"]), float(d["mass"]),
                   float(d.get("friction", 0.8)), float(d.get("rolling_friction", 0.0)),
                   d.get("rest_pose", "upright"))


# -- the catalog ---------------------------------------------------------------------------
def _procedural(category: str, shape: str, splits: dict[str, list[dict[str, float]]]
                ) -> tuple[Variant, ...]:
    out = []
    for split, param_sets in splits.items():
        for k, params in enumerate(param_sets):
            out.append(Variant(f"{category}-{split}-{k}", split,
                               {"kind": "procedural", "shape": shape, "params": params}))
    return tuple(out)


def _boxes(splits: dict[str, list[tuple[float, float, float]]]) -> dict[str, list[dict]]:
    return {s: [{"x": x, "y": y, "z": z} for x, y, z in dims] for s, dims in splits.items()}


def _stretched_mesh(category: str, visual: str, collision: str, base_scale: float,
                    rpy: tuple[float, float, float],
                    splits: dict[str, list[tuple[float, float, float]]]) -> tuple[Variant, ...]:
    """Variants of a single shipped mesh: fixed anisotropic stretches of it, one split each."""
    out = []
    for split, stretches in splits.items():
        for k, stretch in enumerate(stretches):
            out.append(Variant(f"{category}-{split}-{k}", split, {
                "kind": "pybullet_data", "visual": visual, "collision": collision,
                "mesh_scale": [round(base_scale * s, 6) for s in stretch], "rpy": list(rpy)}))
    return tuple(out)


def _random_urdf(number: int) -> Variant:
    split = "test" if number % 10 == 0 else "val" if number % 10 == 5 else "train"
    rel = f"random_urdfs/{number:03d}/{number:03d}.obj"
    return Variant(f"toy-{number:03d}", split, {
        "kind": "pybullet_data", "visual": rel, "collision": rel,
        "mesh_scale": [0.015, 0.015, 0.015], "rpy": [0.0, 0.0, 0.0]})


# Compact random_urdfs shapes (≤ 11 convex parts, 3–12 cm) so contacts stay cheap.
RANDOM_URDFS = (3, 8, 12, 16, 17, 21, 29, 32, 41, 44, 53, 62, 64, 66, 67,  # train
                55, 65, 95, 105, 125, 175,  # val (ending in 5)
                40, 50, 100, 150, 160, 180, 200)  # test (ending in 0)

CATEGORIES: tuple[Category, ...] = (
    Category("box", _procedural("box", "box", _boxes({
        "train": [(0.10, 0.08, 0.06), (0.12, 0.07, 0.05), (0.08, 0.08, 0.08), (0.14, 0.10, 0.05)],
        "val": [(0.11, 0.09, 0.07)],
        "test": [(0.09, 0.06, 0.065)]})),
        scale=(0.8, 1.25), base=True, density=250.0, weight=3.0, poses=(UPRIGHT, ON_SIDE),
        palette=((0.80, 0.62, 0.40), (0.85, 0.20, 0.20), (0.20, 0.45, 0.80), (0.95, 0.85, 0.30),
                 (0.30, 0.70, 0.40), (0.90, 0.90, 0.90))),
    Category("book", _procedural("book", "box", _boxes({
        "train": [(0.21, 0.15, 0.025), (0.18, 0.13, 0.03), (0.24, 0.17, 0.02)],
        "val": [(0.20, 0.14, 0.035)],
        "test": [(0.22, 0.16, 0.028)]})),
        scale=(0.85, 1.15), base=True, density=600.0, weight=2.0, bridge=True, lean=True,
        palette=((0.15, 0.25, 0.55), (0.60, 0.10, 0.15), (0.10, 0.40, 0.25), (0.90, 0.80, 0.60),
                 (0.20, 0.20, 0.20))),
    Category("block", _procedural("block", "box", _boxes({
        "train": [(0.15, 0.05, 0.03), (0.18, 0.04, 0.02), (0.12, 0.035, 0.03)],
        "val": [(0.16, 0.045, 0.025)],
        "test": [(0.14, 0.05, 0.02)]})),
        scale=(0.9, 1.2), density=500.0, bridge=True, lean=True, weight=1.2,
        palette=((0.85, 0.70, 0.50), (0.70, 0.50, 0.30), (0.95, 0.60, 0.20), (0.40, 0.60, 0.90))),
    Category("can", _procedural("can", "cylinder", {
        "train": [{"radius": 0.033, "height": 0.12}, {"radius": 0.04, "height": 0.10},
                  {"radius": 0.03, "height": 0.09}],
        "val": [{"radius": 0.037, "height": 0.11}],
        "test": [{"radius": 0.042, "height": 0.13}]}),
        scale=(0.85, 1.15), density=400.0, poses=(UPRIGHT, LYING_SOMETIMES),
        palette=((0.85, 0.10, 0.10), (0.75, 0.75, 0.80), (0.10, 0.30, 0.70), (0.95, 0.75, 0.10))),
    Category("bottle", _procedural("bottle", "bottle", {
        "train": [{"radius": 0.035, "height": 0.16, "neck_radius": 0.013, "neck_height": 0.05},
                  {"radius": 0.03, "height": 0.13, "neck_radius": 0.012, "neck_height": 0.04},
                  {"radius": 0.04, "height": 0.14, "neck_radius": 0.015, "neck_height": 0.04}],
        "val": [{"radius": 0.033, "height": 0.15, "neck_radius": 0.014, "neck_height": 0.045}],
        "test": [{"radius": 0.038, "height": 0.17, "neck_radius": 0.013, "neck_height": 0.055}]}),
        scale=(0.8, 1.1), density=300.0,
        poses=(LYING_MOSTLY, UPRIGHT_UNEVEN), weight=0.7,
        palette=((0.20, 0.60, 0.30), (0.30, 0.55, 0.85), (0.85, 0.85, 0.90), (0.55, 0.30, 0.15))),
    Category("mug", _procedural("mug", "mug", {
        "train": [{"radius": 0.04, "height": 0.09, "wall": 0.005},
                  {"radius": 0.045, "height": 0.10, "wall": 0.006}],
        "val": [{"radius": 0.042, "height": 0.085, "wall": 0.005}],
        "test": [{"radius": 0.038, "height": 0.11, "wall": 0.005}]})
        + _stretched_mesh("mug", "objects/mug.obj", "objects/mug_col.obj", 1.0, (0.0, 0.0, 0.0),
                          {"train": [(1.0, 1.0, 1.0)]}),
        scale=(0.85, 1.15), density=900.0, poses=(UPRIGHT_UNEVEN,), weight=0.7,
        palette=((0.95, 0.95, 0.95), (0.20, 0.30, 0.60), (0.80, 0.30, 0.20), (0.30, 0.30, 0.30))),
    Category("bowl", _procedural("bowl", "bowl", {
        "train": [{"radius": 0.08, "height": 0.05, "wall": 0.006, "flare_deg": 30.0},
                  {"radius": 0.07, "height": 0.045, "wall": 0.006, "flare_deg": 35.0},
                  {"radius": 0.09, "height": 0.05, "wall": 0.007, "flare_deg": 25.0}],
        "val": [{"radius": 0.075, "height": 0.055, "wall": 0.006, "flare_deg": 30.0}],
        "test": [{"radius": 0.085, "height": 0.045, "wall": 0.006, "flare_deg": 40.0}]}),
        scale=(0.85, 1.15), base=True, density=900.0, container=True,
        palette=((0.95, 0.95, 0.92), (0.60, 0.80, 0.90), (0.90, 0.60, 0.40), (0.40, 0.40, 0.45))),
    Category("plate", _procedural("plate", "plate", {
        "train": [{"radius": 0.10, "thickness": 0.008, "rim_height": 0.02},
                  {"radius": 0.12, "thickness": 0.008, "rim_height": 0.025},
                  {"radius": 0.09, "thickness": 0.007, "rim_height": 0.018}],
        "val": [{"radius": 0.11, "thickness": 0.008, "rim_height": 0.022}],
        "test": [{"radius": 0.105, "thickness": 0.009, "rim_height": 0.02}]}),
        scale=(0.85, 1.15), base=True, density=1200.0, bridge=True, container=True,
        palette=((0.97, 0.97, 0.95), (0.85, 0.90, 0.95), (0.95, 0.85, 0.70), (0.30, 0.45, 0.60))),
    Category("tray", _procedural("tray", "tray", {
        "train": [{"x": 0.24, "y": 0.16, "height": 0.04, "wall": 0.008},
                  {"x": 0.20, "y": 0.20, "height": 0.035, "wall": 0.008},
                  {"x": 0.26, "y": 0.18, "height": 0.03, "wall": 0.006}],
        "val": [{"x": 0.22, "y": 0.17, "height": 0.04, "wall": 0.008}],
        "test": [{"x": 0.25, "y": 0.15, "height": 0.035, "wall": 0.007}]}),
        scale=(0.85, 1.1), base=True, density=600.0, bridge=True, container=True, weight=0.7,
        palette=((0.55, 0.35, 0.20), (0.20, 0.20, 0.22), (0.80, 0.80, 0.75), (0.70, 0.15, 0.15))),
    Category("ball", _procedural("ball", "sphere", {
        "train": [{"radius": 0.03}, {"radius": 0.038}, {"radius": 0.024}],
        "val": [{"radius": 0.034}],
        "test": [{"radius": 0.027}]}),
        scale=(0.97, 1.03), density=300.0, poses=(BALL,), weight=0.4, rolling_friction=1e-2,
        palette=((0.95, 0.40, 0.10), (0.90, 0.90, 0.20), (0.20, 0.70, 0.90), (0.85, 0.20, 0.50))),
    Category("duck", _stretched_mesh("duck", "duck.obj", "duck_vhacd.obj", 0.05,
                                     (HALF_PI, 0.0, 0.0), {
        "train": [(1.0, 1.0, 1.0), (1.1, 0.9, 1.0)],
        "val": [(0.9, 1.05, 1.1)],
        "test": [(1.0, 1.15, 0.9)]}),
        scale=(0.9, 1.3), density=200.0, poses=(UPRIGHT_UNEVEN,), weight=0.6,
        palette=((0.95, 0.85, 0.20), (0.95, 0.95, 0.95), (0.30, 0.70, 0.95))),
    Category("teddy", _stretched_mesh("teddy", "teddy2_VHACD_CHs.obj", "teddy2_VHACD_CHs.obj", 0.1,
                                      (HALF_PI, 0.0, 0.0), {
        "train": [(1.0, 1.0, 1.0), (1.1, 1.0, 0.9)],
        "val": [(0.9, 1.1, 1.0)],
        "test": [(1.05, 0.9, 1.1)]}),
        scale=(1.0, 1.5), density=150.0, poses=(UPRIGHT_UNEVEN,), weight=0.5,
        palette=((0.60, 0.40, 0.25), (0.95, 0.75, 0.80), (0.85, 0.85, 0.80))),
    Category("lego", _stretched_mesh("lego", "lego/lego.obj", BOUNDING_BOX, 0.1,
                                     (HALF_PI, 0.0, 0.0), {
        "train": [(1.0, 1.0, 1.0), (1.2, 1.0, 1.0)],
        "val": [(1.0, 1.0, 1.3)],
        "test": [(1.3, 1.0, 1.15)]}),
        scale=(1.6, 2.2), density=400.0, weight=0.6,
        palette=((0.85, 0.10, 0.10), (0.10, 0.30, 0.80), (0.95, 0.80, 0.10), (0.10, 0.60, 0.20))),
    Category("toy", tuple(_random_urdf(k) for k in RANDOM_URDFS),
        scale=(0.8, 1.2), density=300.0, poses=(UPRIGHT_UNEVEN,), weight=0.8,
        palette=((0.90, 0.30, 0.30), (0.30, 0.80, 0.40), (0.30, 0.40, 0.90), (0.90, 0.70, 0.20),
                 (0.70, 0.30, 0.80))),
)

BY_NAME: dict[str, Category] = {c.name: c for c in CATEGORIES}


def category(name: str) -> Category:
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown category {name!r}; known: {sorted(BY_NAME)}") from None


def variants_by_split() -> dict[str, set[str]]:
    """Variant names of every split (the splits are disjoint by construction)."""
    out: dict[str, set[str]] = {s: set() for s in SPLITS}
    for c in CATEGORIES:
        for v in c.variants:
            out[v.split].add(v.name)
    return out


def rest_pose(cat: Category, name: str) -> RestPose:
    for pose in cat.poses:
        if pose.name == name:
            return pose
    raise KeyError(f"{cat.name} has no rest pose {name!r}")


# -- sampling --------------------------------------------------------------------------------
def _jitter_color(rng: np.random.Generator, rgb: tuple[float, float, float]
                  ) -> tuple[float, float, float, float]:
    c = np.clip(np.asarray(rgb) + rng.uniform(-0.08, 0.08, size=3), 0.0, 1.0)
    return (*(round(float(v), 4) for v in c), 1.0)


def category_weights(cats: list[Category], balanced: bool = False) -> np.ndarray:
    """Draw probabilities of ``cats``: by their weights, or all alike when ``balanced`` (so
    that no category dominates a training set as boxes do by weight)."""
    weights = np.ones(len(cats)) if balanced else np.array([c.weight for c in cats])
    return weights / weights.sum()


# Procedural parameters a size stretch leaves alone: thin walls and angles are not sizes.
UNSTRETCHED_PARAMS = frozenset({"wall", "thickness", "flare_deg"})


def stretched_asset(asset: dict[str, Any], rng: np.random.Generator, stretch: float
                    ) -> dict[str, Any]:
    """A copy of ``asset`` whose sizes are each multiplied by their own factor from
    U(1 − stretch, 1 + stretch): a procedural shape's lengths (not its walls or angles), a mesh's
    three axis scales. Rounded, so scene.json records exactly what was built."""
    def factor() -> float:
        return float(rng.uniform(1.0 - stretch, 1.0 + stretch))

    out = dict(asset)
    if asset["kind"] == "procedural":
        out["params"] = {k: v if k in UNSTRETCHED_PARAMS else round(v * factor(), 5)
                         for k, v in asset["params"].items()}
    elif asset["kind"] == "pybullet_data":
        out["mesh_scale"] = [round(v * factor(), 6) for v in asset["mesh_scale"]]
    else:
        raise ValueError(f"unknown asset kind {asset['kind']!r}")
    return out


def sample_object(rng: np.random.Generator, split: str,
                  only: Callable[[Category], bool] | None = None, flat: bool = False,
                  balanced: bool = False, stretch: float = 0.0) -> ObjectSpec:
    """A random object of ``split``: category by weight, or uniformly when ``balanced``
    (among those ``only`` accepts), then variant, scale, colour and rest pose (one with a flat
    top if ``flat`` and the category has one), and with ``stretch`` > 0 its sizes stretched
    (:func:`stretched_asset`). Drawn values are rounded before use, so scene.json records
    exactly what was built."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    cats = [c for c in CATEGORIES if c.variants_in(split) and (only is None or only(c))]
    cat = cats[int(rng.choice(len(cats), p=category_weights(cats, balanced)))]
    variants = cat.variants_in(split)
    variant = variants[int(rng.integers(len(variants)))]
    scale = round(float(rng.uniform(*cat.scale)), 4)
    color = _jitter_color(rng, cat.palette[int(rng.integers(len(cat.palette)))])
    flat_poses = [q for q in cat.poses if q.flat_top]
    poses = flat_poses if flat and flat_poses else list(cat.poses)
    pose_w = np.array([q.weight for q in poses])
    pose = poses[int(rng.choice(len(poses), p=pose_w / pose_w.sum()))]
    # Drawn last and only when asked, so that default draws stay what they always were.
    asset = stretched_asset(variant.asset, rng, stretch) if stretch > 0 else variant.asset
    mass = cat.density * asset_volume(asset, scale)
    mass = round(float(np.clip(mass, *MASS_RANGE_KG)), 4)
    return ObjectSpec(cat.name, variant.name, asset, scale, color, mass, cat.friction,
                      cat.rolling_friction, pose.name)
