"""A model's grasp order, re-planned after every pick: the closed loop of a real robot.

Before each pick the simulated camera looks at what is left on the table (``sim.observe``),
the model predicts objects and their relation tree on that view, and the arm takes the first
object of the predicted order it has not tried yet — detect, order, grasp, execute, repeated,
as GVMRN's robot does. An object hidden under another, or merged with it, in the first view
can be found once what covered it is gone; a wrong pair is predicted afresh on a simpler pile.

With predicted grasps, each pick uses the grasp network's grasp from the same new view. When no
detection matches an untried object on the table, the arm takes the lowest-numbered untried one
(as the one-look order appends the objects it never saw) and the step says so.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import pybullet as p

from annotator import Labels, Scene
from sim.observe import Snapshot, observe, require_generated

from .predicted_order import lifted_grasps, match_boxes

if TYPE_CHECKING:
    from models.pipeline import Prediction
    from sim.arm import ArmRun


@dataclass(frozen=True)
class ReplanStep:
    """What the model saw and chose before one pick."""

    pick: int  # 1-based
    on_table: int  # objects left on the table (seen or not)
    detections: int
    order: list[int]  # the predicted order of this view, in labelled object ids
    chosen: int
    unseen: bool  # no detection matched an untried object: ``chosen`` is the fallback
    ms: float  # render + predict

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Replanner:
    """``ArmRun``'s ``choose`` for a re-planned predicted order. ``predict``: a view → the
    model's prediction (e.g. ``models.Pipeline.predict``). Call ``close`` when done: it owns a
    PyBullet client of its own for rendering."""

    scene: Scene
    predict: Callable[[Snapshot], Prediction]
    grasps: bool = False  # also take each pick's grasp from the grasp network's new view
    max_opening: float = 0.3
    steps: list[ReplanStep] = field(default_factory=list)
    _client: int | None = None

    def __post_init__(self) -> None:
        require_generated(self.scene)  # say so before the run, not at its first pick

    def __call__(self, run: ArmRun) -> int | None:
        untried = [i for i in run.on_table() if i not in run.order]
        if not untried:
            return None
        t0 = time.perf_counter()
        if self._client is None:
            self._client = p.connect(p.DIRECT)
        pick = len(run.order) + 1
        view = observe(self._client, self.scene, run.world, run.on_table(),
                       name=f"{self.scene.id} before pick {pick}")
        prediction = self.predict(view)
        boxes = view.boxes()
        mapping = match_boxes(prediction, list(boxes.values()), list(boxes))
        order = [mapping[d] for d in prediction.order if d in mapping]
        chosen = next((i for i in order if i in untried), None)
        unseen = chosen is None
        if chosen is None:
            chosen = untried[0]
        if self.grasps:
            grasp = lifted_grasps(prediction, mapping, view, self.max_opening).get(chosen)
            run.grasps.pop(chosen, None)  # a grasp of an older view no longer fits
            if grasp is not None:
                run.grasps[chosen] = grasp
        self.steps.append(ReplanStep(pick, len(run.on_table()), len(prediction.boxes), order,
                                     chosen, unseen, (time.perf_counter() - t0) * 1e3))
        return chosen

    def close(self) -> None:
        if self._client is not None:
            p.disconnect(self._client)
            self._client = None


def shared_replanner(scene: Scene, labels: Labels, grasps: bool, max_opening: float
                     ) -> Replanner:
    """A replanner with the app's shared bundled models (the Robot tab's)."""
    from .predicted_order import shared_predict

    return Replanner(scene, shared_predict, grasps, max_opening)


_PIPELINES: dict[bool, object] = {}


def bench_replanner(scene: Scene, labels: Labels, grasps: bool = False,
                    max_opening: float = 0.3) -> Replanner:
    """A replanner with the bundled models, loaded once per process (the benchmark's workers
    call this; one torch thread each, so workers do not fight over the cores)."""
    import torch

    from models.grasp_predict import DEFAULT_GRASPS
    from models.pipeline import Pipeline

    if grasps not in _PIPELINES:
        torch.set_num_threads(1)
        _PIPELINES[grasps] = Pipeline(grasps=DEFAULT_GRASPS) if grasps else Pipeline()
    return Replanner(scene, _PIPELINES[grasps].predict, grasps, max_opening)
