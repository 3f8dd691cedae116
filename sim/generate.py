"""One synthetic scene: sample objects, stack them, settle, label support physically, render.

All randomness of a scene comes from ``SeedSequence([seed, index, attempt])``, so a scene does
not depend on which worker makes it or what it made before. An attempt whose objects fall off
the table, do not come to rest, or are barely visible from every camera tried is thrown away
and the scene is sampled again with ``attempt + 1`` — never labelled wrongly.
"""
from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from annotator import Labels, LabeledObject, Relation, bbox_from_mask, write_scene

from . import world
from .camera import View
from .catalog import ObjectSpec
from .physics_labels import break_cycles, removal_dependencies
from .placement import place_objects
from .probes import fell_off_table
from .scene_options import SceneOptions
from .render import Frame, Lighting
from .report import SceneStats, pair_counts
from .viewpoint import choose_view

GENERATOR_NAME = "stacklens.sim"
GENERATOR_VERSION = "1"
MAX_ATTEMPTS = 30
TABLE_COLORS = ((0.55, 0.45, 0.35), (0.70, 0.60, 0.45), (0.45, 0.47, 0.50), (0.80, 0.80, 0.78),
                (0.35, 0.25, 0.20))

FELL_OFF, MOVING, OCCLUDED = "fell off the table", "still moving", "barely visible"


@dataclass
class StageTimes:
    """Seconds spent per stage (all attempts of a scene together)."""

    place: float = 0.0  # sampling and positioning objects (settling excluded)
    settle: float = 0.0  # stepping the world to rest, after each object and at the end
    labels: float = 0.0
    render: float = 0.0
    write: float = 0.0


@dataclass
class SceneResult:
    scene_id: str
    scene: dict[str, Any]
    labels: Labels
    frame: Frame
    rejections: list[str] = field(default_factory=list)  # why earlier attempts were re-sampled
    camera_redraws: int = 0
    placement_redraws: int = 0
    cycles_dropped: int = 0
    times: StageTimes = field(default_factory=StageTimes)

    def stats(self, index: int) -> SceneStats:
        return SceneStats(self.scene_id, index, len(self.labels.objects),
                          len(self.labels.relations), pair_counts(self.labels),
                          tuple(self.rejections), self.camera_redraws, self.placement_redraws,
                          self.cycles_dropped, asdict(self.times))


class Rejected(Exception):
    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def scene_id(split: str, seed: int, index: int) -> str:
    return f"{split}-s{seed}-{index:05d}"


def attempt_rngs(seed: int, index: int, attempt: int
                 ) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for the layout and the viewpoint of one attempt."""
    layout, view = np.random.SeedSequence([seed, index, attempt]).spawn(2)
    return np.random.default_rng(layout), np.random.default_rng(view)


_CLIENT: int | None = None
_CLIENT_LOCK = threading.Lock()  # one scene at a time on the shared client (the app has threads)


def process_client() -> int:
    """This process's physics client (one per worker process, reset for every scene)."""
    global _CLIENT
    if _CLIENT is None:
        _CLIENT = world.connect()
    return _CLIENT


# -- one attempt -------------------------------------------------------------------------------
def _objects_centre(poses: list[world.Pose]) -> np.ndarray:
    pts = np.array([q.position for q in poses])
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    centre[2] = min(centre[2], 0.05)  # aim low at tall piles: the table stays in view
    return centre


def _attempt(client: int, seed: int, index: int, attempt: int, objects: tuple[int, int],
             split: str, times: StageTimes, options: SceneOptions = SceneOptions()
             ) -> SceneResult:
    layout_rng, view_rng = attempt_rngs(seed, index, attempt)
    n = int(layout_rng.integers(objects[0], objects[1] + 1))
    table_rgba = (*TABLE_COLORS[int(layout_rng.integers(len(TABLE_COLORS)))], 1.0)

    t0 = time.perf_counter()
    world.reset_world(client, table_rgba)
    placement = place_objects(client, n, split, layout_rng, options)
    times.place += time.perf_counter() - t0 - placement.settle_seconds
    times.settle += placement.settle_seconds
    bodies, specs, settle_steps = placement.bodies, placement.specs, placement.settle_steps
    if placement.fell_off or any(fell_off_table(client, b) for b in bodies):
        raise Rejected(FELL_OFF)
    if not placement.at_rest:
        raise Rejected(MOVING)

    poses = [world.body_pose(client, b) for b in bodies]
    # The view first: it is what rejects most attempts, and it is cheaper than the labels.
    t0 = time.perf_counter()
    chosen = choose_view(client, view_rng, bodies, _objects_centre(poses))
    times.render += time.perf_counter() - t0
    if chosen is None:
        raise Rejected(OCCLUDED)
    view, lighting, frame = chosen.view, chosen.lighting, chosen.frame
    t0 = time.perf_counter()
    edges = removal_dependencies(client, bodies)
    kept, dropped = break_cycles(edges, {b: q.position[2] for b, q in zip(bodies, poses)})
    times.labels += time.perf_counter() - t0
    instance_of = {b: k + 1 for k, b in enumerate(bodies)}
    labels = _labels(specs, frame, [(instance_of[c], instance_of[q]) for c, q in kept])
    scene = _scene_dict(scene_id(split, seed, index), seed, index, attempt, objects, split,
                        specs, placement.moves, poses, view, lighting, table_rgba, settle_steps)
    scene["generator"].update(options.generator_fields())  # only those set: see SceneOptions
    return SceneResult(scene["id"], scene, labels, frame, camera_redraws=chosen.redraws,
                       placement_redraws=placement.redrawn, cycles_dropped=len(dropped),
                       times=times)


def _labels(specs: list[ObjectSpec], frame: Frame, relations: list[tuple[int, int]]) -> Labels:
    # Object ids are the instance values 1..N; boxes come from the instance mask.
    objects = tuple(LabeledObject(k + 1, s.category, bbox_from_mask(frame.instances == k + 1),
                                  k + 1) for k, s in enumerate(specs))
    return Labels(objects, tuple(Relation(c, q) for c, q in sorted(relations)), status="labeled",
                  updated_at=None, updated_by="stacklens generate")


def _versions() -> dict[str, str]:
    out = {}
    for package in ("pybullet", "numpy", "trimesh"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = "unknown"
    return out


def _scene_dict(sid: str, seed: int, index: int, attempt: int, objects: tuple[int, int],
                split: str, specs: list[ObjectSpec], moves: list[str], poses: list[world.Pose],
                view: View, lighting: Lighting, table_rgba: tuple[float, ...],
                settle_steps: int) -> dict[str, Any]:
    return {
        "id": sid,
        "source": "synthetic",
        "camera": view.camera().to_dict(),
        "generator": {
            "name": GENERATOR_NAME, "version": GENERATOR_VERSION, "seed": seed, "index": index,
            "attempt": attempt, "split": split, "objects": [objects[0], objects[1]],
            "settle_steps": settle_steps, "time_step": world.TIME_STEP,
            "view": {"fov_deg": view.fov_deg, "near": view.near, "far": view.far},
            "lighting": {"direction": list(lighting.direction), "color": list(lighting.color),
                         "ambient": lighting.ambient, "diffuse": lighting.diffuse,
                         "specular": lighting.specular, "shadow": lighting.shadow},
            "table": {"half_extents": list(world.TABLE_HALF_EXTENTS),
                      "color_rgba": list(table_rgba), "top_z": 0.0},
        },
        "provenance": {"tool": "stacklens generate", **_versions()},
        "objects": [{"instance": k + 1, **spec.to_dict(), "move": move, "pose": pose.to_dict()}
                    for k, (spec, move, pose) in enumerate(zip(specs, moves, poses))],
    }


# -- public ----------------------------------------------------------------------------------
def make_scene(seed: int, index: int, objects: tuple[int, int] = (2, 5), split: str = "train",
               client: int | None = None, max_attempts: int = MAX_ATTEMPTS,
               options: SceneOptions = SceneOptions()) -> SceneResult:
    """Scene ``index`` of the dataset ``seed`` in memory, re-sampling rejected attempts; its
    objects drawn as ``options`` say (:class:`~sim.scene_options.SceneOptions`)."""
    if not 1 <= objects[0] <= objects[1]:
        raise ValueError(f"objects must be (min, max) with 1 ≤ min ≤ max, got {objects}")
    if client is None:
        with _CLIENT_LOCK:
            return make_scene(seed, index, objects, split, process_client(), max_attempts,
                              options)
    times = StageTimes()
    rejections: list[str] = []
    for attempt in range(max_attempts):
        try:
            result = _attempt(client, seed, index, attempt, objects, split, times, options)
        except Rejected as exc:
            rejections.append(exc.reason)
            continue
        result.rejections = rejections
        result.scene["generator"]["rejected_attempts"] = list(rejections)
        return result
    raise RuntimeError(f"scene {scene_id(split, seed, index)}: no valid layout in {max_attempts} "
                       f"attempts ({', '.join(sorted(set(rejections)))})")


def write_result(out_dir: Path, result: SceneResult) -> Path:
    folder = Path(out_dir) / result.scene_id
    t0 = time.perf_counter()
    write_scene(folder, result.scene, result.labels, result.frame.rgb, result.frame.depth_mm,
                result.frame.instances)
    result.times.write += time.perf_counter() - t0
    return folder


def generate_scene(out_dir: Path, seed: int, index: int, objects: tuple[int, int] = (2, 5),
                   split: str = "train", options: SceneOptions = SceneOptions()) -> Path:
    """Generate scene ``index`` and write it to ``out_dir/<scene_id>/``; returns that folder."""
    return write_result(out_dir, make_scene(seed, index, objects, split, options=options))
