"""Grasp labels from simulation: antipodal candidates per object, each tried with the floating
Panda hand in the rebuilt scene, successes stored as image rectangles with their contacts.

A scene's labels depend only on its scene.json and the seed (``SeedSequence([seed, crc32(scene
id), instance])`` per object), not on the worker or on the other scenes.

Rectangle convention (VMRD / Cornell): centre = the projected grasp centre; θ = image angle of
the projected closing axis; ``w`` = projected length of the opening the fingers need (the
object's width between the contacts plus 1 cm of clearance each side, at most the 8 cm maximum)
along the closing axis; ``h`` = projected finger-pad width (the jaw size). ``contacts`` are the
two surface points the finger pads' centres close on (world metres, the scene as captured;
the trial checked that both fingers touch the object there); ``approach`` is the direction the
hand moved in along its fingers.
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
from .panda_hand import MAX_OPENING_M, PAD_WIDTH_M, Hand, load_hand
from .rebuild import object_spec, rebuild_world, scene_view
from .render import FAR_AWAY

PER_OBJECT = 12  # simulated trials per object
CANDIDATE_POOL = 6  # candidates sampled per trial wanted (collisions are rejected cheaply)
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
    skipped: list[str] = field(default_factory=list)  # scenes that could not be labelled, why

    def add(self, other: "GraspStats") -> None:
        for name in ("scenes", "objects", "objects_with_grasp", "candidates", "rejected",
                     "trials", "successes", "seconds"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        for k, v in other.reasons.items():
            self.reasons[k] = self.reasons.get(k, 0) + v
        self.skipped.extend(other.skipped)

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
                f"outcomes: {reasons}\n{rate}"
                + "".join(f"\nskipped {why}" for why in self.skipped))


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


def _park(client: int, far: list[int]) -> None:
    """Move bodies apart far below the table, where they fall freely and meet nothing
    (stepping them costs next to nothing)."""
    for k, b in enumerate(far):
        p.resetBasePositionAndOrientation(b, (FAR_AWAY[0] + 2.0 * k, FAR_AWAY[1], FAR_AWAY[2]),
                                          (0, 0, 0, 1), physicsClientId=client)


def resting_on(labels: Labels, object_id: int) -> set[int]:
    """Ids of the objects resting on ``object_id``, directly or through others (its children,
    their children, …)."""
    children: dict[int, list[int]] = {}
    for r in labels.relations:
        children.setdefault(r.parent, []).append(r.child)
    out: set[int] = set()
    todo = list(children.get(object_id, []))
    while todo:
        k = todo.pop()
        if k not in out:
            out.add(k)
            todo.extend(children.get(k, []))
    return out


@dataclass
class _Trials:
    """The simulated world of one scene, ready for trials."""

    client: int
    hand: Hand
    state: int  # the rebuilt scene with the parked hand
    bodies: dict[int, int]  # object id → body
    view: View
    table: int = 0  # reset_world's first body


def _clear_above(world_: _Trials, labels: Labels, object_id: int, clear_above: bool
                 ) -> list[int]:
    """Restore the scene; with ``clear_above``, park what rests on the object (in the grasp
    order it has been picked before). Returns the other bodies still present."""
    client, bodies = world_.client, world_.bodies
    p.restoreState(world_.state, physicsClientId=client)
    above = resting_on(labels, object_id) if clear_above else set()
    _park(client, [bodies[k] for k in sorted(above) if k in bodies])
    return [b for k, b in bodies.items() if k not in above and k != object_id]


def _local_state(world_: _Trials, object_id: int, present: list[int]) -> tuple[int, list[int]]:
    """Park the bodies no trial on the object can reach and save that world: (state, the
    bodies a trial must watch, table included)."""
    near = neighbours(world_.client, world_.bodies[object_id], present)
    _park(world_.client, [b for b in present if b not in near])
    return p.saveState(physicsClientId=world_.client), [world_.table] + near


def _prepare(client: int, scene: Scene, labels: Labels) -> _Trials:
    """Rebuild the scene's world with a parked hand and save it."""
    by_instance = rebuild_world(client, scene)
    bodies = {o.id: by_instance[o.instance] for o in labels.objects
              if o.instance is not None and o.instance in by_instance}
    hand = load_hand(client)
    p.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, physicsClientId=client)
    return _Trials(client, hand, p.saveState(physicsClientId=client), bodies, scene_view(scene))


def try_grasp(client: int, scene: Scene, labels: Labels, object_id: int, centre: np.ndarray,
              axis: np.ndarray, approach: np.ndarray, clear_above: bool = True) -> TrialResult:
    """One simulated trial of a given 3D grasp (e.g. a network's prediction lifted to 3D):
    grasp ``centre`` (world), closing ``axis`` and ``approach`` (unit, perpendicular), tried
    from the given approach direction only (the hand may still stop short along it, at the
    shallower of :data:`~sim.grasp_trials.DEPTHS_M`). A stored label replays as
    ``centre = mean(contacts)``, ``axis = contacts[1] − contacts[0]``, ``approach``. The world
    of ``client`` is rebuilt from ``scene``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    centre = np.asarray(centre, float)
    cand = Candidate(centre - axis * 0.01, centre + axis * 0.01, np.asarray(approach, float))
    world_ = _prepare(client, scene, labels)
    try:
        if object_id not in world_.bodies:
            raise KeyError(f"scene {scene.id} has no simulated object {object_id}")
        present = _clear_above(world_, labels, object_id, clear_above)
        local, others = _local_state(world_, object_id, present)
        try:
            return run_trial(client, world_.hand, local, world_.bodies[object_id], others, cand,
                             search=False)
        finally:
            p.removeState(local, physicsClientId=client)
    finally:
        p.removeState(world_.state, physicsClientId=client)


def _label_object(world_: _Trials, labels: Labels, object_id: int, rng: np.random.Generator,
                  per_object: int, clear_above: bool, stats: GraspStats) -> tuple[Grasp, ...]:
    """Simulated successes on one object, from at most ``per_object`` simulated trials."""
    client, body = world_.client, world_.bodies[object_id]
    present = _clear_above(world_, labels, object_id, clear_above)
    candidates = sample_candidates(client, body, rng, CANDIDATE_POOL * per_object,
                                   world_.view.T_world_camera[:3, 3])
    local, others = _local_state(world_, object_id, present)
    grasps, trials = [], 0
    try:
        for cand in candidates:
            stats.candidates += 1
            result: TrialResult = run_trial(client, world_.hand, local, body, others, cand)
            stats.reasons[result.reason] = stats.reasons.get(result.reason, 0) + 1
            if not result.simulated:
                stats.rejected += 1
                continue
            trials += 1
            if result.success:
                # The pads' centres close on the candidate's two surface points, which lie
                # exactly on the object as captured (the simulated contact patches are spread
                # over the pads and move with the object while it is squeezed).
                cand = result.candidate
                grasps.append(rectangle(world_.view, cand, (cand.p1, cand.p2)))
            if trials >= per_object:
                break
    finally:
        p.removeState(local, physicsClientId=client)
    stats.trials += trials
    stats.successes += len(grasps)
    stats.objects_with_grasp += bool(grasps)
    return tuple(grasps)


def label_scene(client: int, scene: Scene, labels: Labels, seed: int = 0,
                per_object: int = PER_OBJECT, clear_above: bool = True
                ) -> tuple[Labels, GraspStats]:
    """Labels with every object's grasps replaced by the simulated successes (at most
    ``per_object`` simulated trials each). The world of ``client`` is rebuilt from ``scene``.
    With ``clear_above`` (the default), each object is tried as it would be when its turn
    comes in the grasp order: with the objects resting on it (labels.relations) removed;
    otherwise in the scene exactly as captured."""
    t0 = time.perf_counter()
    trials = _prepare(client, scene, labels)
    bodies = trials.bodies
    stats = GraspStats(scenes=1)
    objects = []
    try:
        for obj in labels.objects:
            if obj.id not in bodies:
                objects.append(obj)
                continue
            stats.objects += 1
            rng = object_rng(seed, scene.id, obj.instance)
            grasps = _label_object(trials, labels, obj.id, rng, per_object, clear_above, stats)
            objects.append(replace(obj, grasps=grasps))
    finally:
        p.restoreState(trials.state, physicsClientId=client)
        p.removeState(trials.state, physicsClientId=client)
    stats.seconds = time.perf_counter() - t0
    return replace(labels, objects=tuple(objects)), stats


def _check_rebuildable(path: Path, scene: Scene) -> None:
    """A clear message when the simulator cannot rebuild the scene's world."""
    if scene.source != "synthetic" or not scene.objects:
        raise ValueError(f"{path}: grasp labels need a synthetic scene that lists its objects' "
                         f"assets and poses (source {scene.source!r}, "
                         f"{len(scene.objects)} object(s))")
    if "fov_deg" not in scene.generator.get("view", {}):
        raise ValueError(f"{path}: generator.view.fov_deg is missing (not made by stacklens "
                         f"generate?)")
    for k, entry in enumerate(scene.objects):
        try:
            object_spec(entry)
            if entry["asset"].get("kind") not in ("procedural", "pybullet_data"):
                raise ValueError(entry["asset"].get("kind"))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"{path}: objects[{k}] is not an object the simulator can rebuild "
                             f"(asset, scale, colour, mass and pose expected; {exc!r})") from None


def label_scene_dir(folder: Path, seed: int = 0, per_object: int = PER_OBJECT,
                    client: int | None = None, clear_above: bool = True) -> GraspStats:
    """Simulate grasps for the synthetic scene in ``folder`` and rewrite its labels.json."""
    folder = Path(folder)
    scene = load_scene(folder)
    _check_rebuildable(folder / "scene.json", scene)
    labels = load_labels(folder, scene.camera)
    own = client is None
    client = world.connect() if own else client
    try:
        new, stats = label_scene(client, scene, labels, seed, per_object, clear_above)
    finally:
        if own:
            p.disconnect(physicsClientId=client)
    save_labels(folder, new, scene.camera)
    return stats
