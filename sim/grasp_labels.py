"""Grasp labels from simulation: antipodal candidates per object, each tried with the floating
Panda hand in the rebuilt scene, successes stored as image rectangles with their contacts.

A scene's labels depend only on its scene.json and the seed (``SeedSequence([seed, crc32(scene
id), instance])`` per object), not on the worker or on the other scenes.

Rectangle convention (VMRD / Cornell): centre = the projected grasp centre; θ = image angle of
the projected closing axis; ``w`` = projected length of the opening the fingers need (the
object's width between the contacts plus 1 cm of clearance each side, at most the 8 cm maximum)
along the closing axis; ``h`` = projected finger-pad width (the jaw size).
"""
from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pybullet as p

from annotator import Grasp, Labels, Scene, load_labels, load_scene, save_labels

from . import world
from .camera import View, project
from .grasp_candidates import Candidate, sample_candidates
from .grasp_trials import SOLVER_ITERATIONS, TrialResult, neighbours, run_trial
from .panda_hand import MAX_OPENING_M, PAD_WIDTH_M, load_hand
from .rebuild import rebuild_world, scene_view
from .render import FAR_AWAY

PER_OBJECT = 12  # simulated trials per object
CANDIDATE_POOL = 4  # candidates sampled per trial wanted (collisions are rejected cheaply)
CLEARANCE_M = 0.01


@dataclass
class GraspStats:
    """Counts of one or more scenes. ``trials``: simulated trials (candidates rejected by the
    collision check before any physics are counted in ``rejected``)."""

    scenes: int = 0
    objects: int = 0
    objects_with_grasp: int = 0
    candidates: int = 0
    rejected: int = 0
    trials: int = 0
    successes: int = 0
    seconds: float = 0.0
    reasons: dict[str, int] = field(default_factory=dict)

    def add(self, other: "GraspStats") -> None:
        for name in ("scenes", "objects", "objects_with_grasp", "candidates", "rejected",
                     "trials", "successes", "seconds"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        for k, v in other.reasons.items():
            self.reasons[k] = self.reasons.get(k, 0) + v

    @property
    def share_with_grasp(self) -> float:
        return self.objects_with_grasp / self.objects if self.objects else 0.0

    def summary(self, wall_seconds: float | None = None, workers: int = 1) -> str:
        """Counts, outcomes and rates: trials per second of labelling time in one process,
        and with ``wall_seconds`` the rate of the whole run (all workers)."""
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(self.reasons.items())) or "none"
        rate = f"{self.trials / self.seconds:.1f} trials/s per process" if self.seconds else ""
        if wall_seconds:
            rate += (f"; {self.trials / wall_seconds:.1f} trials/s overall ({wall_seconds:.1f} s "
                     f"wall, {workers} worker(s))")
        return (f"{self.scenes} scene(s), {self.objects} object(s): {self.objects_with_grasp} "
                f"with at least one grasp ({100 * self.share_with_grasp:.1f} %)\n"
                f"{self.candidates} candidates: {self.rejected} rejected by the collision check, "
                f"{self.trials} simulated trials, {self.successes} successes "
                f"({100 * self.successes / max(self.trials, 1):.1f} % of trials)\n"
                f"outcomes: {reasons}\n{rate}")


def object_rng(seed: int, scene_id: str, instance: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(scene_id.encode()),
                                                         instance]))


def rectangle(view: View, candidate: Candidate, contacts: tuple[np.ndarray, np.ndarray] | None
              = None) -> Grasp:
    """The image rectangle of a grasp (see the module docstring); ``contacts`` are kept."""
    c, a = candidate.centre, candidate.axis
    x = np.cross(a, candidate.approach)  # across the finger pads
    opening = min(candidate.width + 2 * CLEARANCE_M, MAX_OPENING_M)
    pts = np.stack([c, c - a * opening / 2, c + a * opening / 2, c - x * PAD_WIDTH_M / 2,
                    c + x * PAD_WIDTH_M / 2])
    uv, _ = project(view, pts)
    along = uv[2] - uv[1]
    theta = math.degrees(math.atan2(along[1], along[0]))
    theta = (theta + 90.0) % 180.0 - 90.0  # a rectangle turned by 180° is the same grasp
    w = max(float(np.linalg.norm(along)), 1.0)
    h = max(float(np.linalg.norm(uv[4] - uv[3])), 1.0)
    kept = None if contacts is None else tuple(tuple(round(float(v), 5) for v in q)
                                               for q in contacts)
    return Grasp(round(float(uv[0, 0]), 2), round(float(uv[0, 1]), 2), round(w, 2), round(h, 2),
                 round(theta, 2), contacts=kept,
                 approach=tuple(round(float(v), 5) for v in candidate.approach))


def _isolated_state(client: int, far: list[int]) -> int:
    """A saved state of the current world with the ``far`` bodies parked apart far below the
    table, where they fall freely and meet nothing (stepping them costs next to nothing)."""
    for k, b in enumerate(far):
        p.resetBasePositionAndOrientation(b, (FAR_AWAY[0] + 2.0 * k, FAR_AWAY[1], FAR_AWAY[2]),
                                          (0, 0, 0, 1), physicsClientId=client)
    return p.saveState(physicsClientId=client)


def label_scene(client: int, scene: Scene, labels: Labels, seed: int = 0,
                per_object: int = PER_OBJECT) -> tuple[Labels, GraspStats]:
    """Labels with every object's grasps replaced by the simulated successes (at most
    ``per_object`` simulated trials each). The world of ``client`` is rebuilt from ``scene``."""
    t0 = time.perf_counter()
    bodies = rebuild_world(client, scene)
    hand = load_hand(client)
    table = 0  # reset_world's first body
    p.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, physicsClientId=client)
    state = p.saveState(physicsClientId=client)
    view = scene_view(scene)
    camera_position = view.T_world_camera[:3, 3]
    stats = GraspStats(scenes=1)
    objects = []
    try:
        for obj in labels.objects:
            body = bodies.get(obj.instance) if obj.instance is not None else None
            if body is None:
                objects.append(obj)
                continue
            stats.objects += 1
            rng = object_rng(seed, scene.id, obj.instance)
            p.restoreState(state, physicsClientId=client)
            candidates = sample_candidates(client, body, rng, CANDIDATE_POOL * per_object,
                                           camera_position)
            others = [table] + neighbours(client, body, list(bodies.values()))
            local = _isolated_state(client, [b for b in bodies.values()
                                             if b != body and b not in others])
            grasps, trials = [], 0
            for cand in candidates:
                stats.candidates += 1
                result: TrialResult = run_trial(client, hand, local, body, others, cand)
                stats.reasons[result.reason] = stats.reasons.get(result.reason, 0) + 1
                if not result.simulated:
                    stats.rejected += 1
                    continue
                trials += 1
                if result.success:
                    grasps.append(rectangle(view, cand, result.contacts))
                if trials >= per_object:
                    break
            p.removeState(local, physicsClientId=client)
            stats.trials += trials
            stats.successes += len(grasps)
            stats.objects_with_grasp += bool(grasps)
            objects.append(replace(obj, grasps=tuple(grasps)))
    finally:
        p.restoreState(state, physicsClientId=client)
        p.removeState(state, physicsClientId=client)
    stats.seconds = time.perf_counter() - t0
    return replace(labels, objects=tuple(objects)), stats


def label_scene_dir(folder: Path, seed: int = 0, per_object: int = PER_OBJECT,
                    client: int | None = None) -> GraspStats:
    """Simulate grasps for the synthetic scene in ``folder`` and rewrite its labels.json."""
    folder = Path(folder)
    scene = load_scene(folder)
    if scene.source != "synthetic" or not scene.objects:
        raise ValueError(f"{folder / 'scene.json'}: grasp labels need a synthetic scene with "
                         f"its objects' assets and poses (source is {scene.source!r})")
    labels = load_labels(folder, scene.camera)
    own = client is None
    client = world.connect() if own else client
    try:
        new, stats = label_scene(client, scene, labels, seed, per_object)
    finally:
        if own:
            p.disconnect(physicsClientId=client)
    save_labels(folder, new, scene.camera)
    return stats
