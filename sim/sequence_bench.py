"""The safe-sequence benchmark: the arm clears every scene of a folder in a given order, and
the results are counted overall and by object count.

A scene is *safe* (GSAGED's Table VI criterion, in simulation) when every object was removed in
order without moving any other object on the table by more than 2 cm or 10°. Scenes run in
parallel over processes, each with its own PyBullet client; the result depends only on the
scenes, the orders, the grasp source and the seed, not on the number of workers.
"""
from __future__ import annotations

import multiprocessing
import time
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from annotator import Store

from .arm import ArmConfig
from .grasp_poses import GraspPose
from .scene_world import PreviewUnavailable
from .sequence import make_plan, start_run


@dataclass(frozen=True)
class SceneRecord:
    key: str
    n_objects: int
    order: list[int]
    safe: bool
    grasp_attempts: int
    grasp_successes: int
    objects_removed: int
    mean_disturbance_m: float
    sim_seconds: float
    wall_seconds: float
    error: str = ""  # the scene could not be simulated (it then counts as not safe)
    grasp_sources: dict[str, int] = field(default_factory=dict)  # executed picks by source
    replans: list[dict] = field(default_factory=list)  # closed loop: what was seen per pick


_CLIENT: int | None = None


def _client() -> int:
    global _CLIENT
    if _CLIENT is None:
        import pybullet as p

        _CLIENT = p.connect(p.DIRECT)
    return _CLIENT


def run_one(root: str, key: str, order: str | Sequence[int], grasps: str, seed: int,
            fixed_grasps: Mapping[int, GraspPose] | None = None,
            replanner: Callable | None = None) -> SceneRecord:
    """Clear one scene headless (in this process's client). ``fixed_grasps``: the predicted
    grasps of the scene (labelled object id → grasp) for ``grasps="predicted"``.
    ``replanner``: (scene, labels) → a closed-loop chooser with ``steps`` and ``close()``
    (such as ``app.replanned_order.bench_replanner``), used instead of ``order``."""
    t0 = time.perf_counter()
    scene, labels = Store(root).load(key)
    n = len(labels.objects)
    chooser = None
    try:  # a scene that cannot be looked at again is an error record, like one not simulated
        chooser = replanner(scene, labels) if replanner is not None else None
        plan = make_plan(scene, labels, chooser or order, grasps, seed,
                         predicted_grasps=fixed_grasps if grasps == "predicted" else None)
        run = start_run(_client(), scene, labels, plan, ArmConfig())
        summary = run.run()
    except PreviewUnavailable as exc:
        return SceneRecord(key, n, [], False, 0, 0, 0, 0.0, 0.0, time.perf_counter() - t0,
                           str(exc))
    finally:
        if chooser is not None:
            chooser.close()
    sources: dict[str, int] = defaultdict(int)
    for o in summary.outcomes:
        if o.grasp is not None and o.status not in ("unreachable", "no grasp"):
            sources[o.grasp.source.split()[0]] += 1
    return SceneRecord(key, n, list(run.order), summary.safe, summary.grasp_attempts,
                       summary.grasp_successes, summary.objects_removed,
                       summary.mean_disturbance_m, summary.sim_seconds,
                       time.perf_counter() - t0, grasp_sources=dict(sorted(sources.items())),
                       replans=[s.to_dict() for s in getattr(chooser, "steps", [])])


def _metrics(records: Sequence[SceneRecord]) -> dict:
    attempts = sum(r.grasp_attempts for r in records)
    objects = sum(r.n_objects for r in records)
    sources: dict[str, int] = defaultdict(int)
    for r in records:
        for k, v in r.grasp_sources.items():
            sources[k] += v
    return {
        "safe_rate": float(np.mean([r.safe for r in records])) if records else 0.0,
        "grasp_success": sum(r.grasp_successes for r in records) / attempts if attempts else 0.0,
        "objects_removed": sum(r.objects_removed for r in records) / objects if objects else 0.0,
        "mean_disturbance_m": float(np.mean([r.mean_disturbance_m for r in records]))
        if records else 0.0,
        "n": len(records),
        "grasp_sources": dict(sorted(sources.items())),  # executed picks by grasp source
    }


def summarise(records: Sequence[SceneRecord]) -> dict:
    """Overall and per object count (keys are the counts as strings)."""
    by_count: dict[int, list[SceneRecord]] = defaultdict(list)
    for r in records:
        by_count[r.n_objects].append(r)
    return {"overall": _metrics(records),
            "by_objects": {str(k): _metrics(v) for k, v in sorted(by_count.items())}}


def bench_sequence(data: Path, order: str, grasps: str = "analytic", workers: int = 1,
                   seed: int = 0, orders: Mapping[str, Sequence[int]] | None = None,
                   limit: int | None = None, progress: bool = True,
                   grasp_sets: Mapping[str, Mapping[int, GraspPose]] | None = None,
                   replanner: Callable | None = None) -> dict:
    """Run the arm on every scene of ``data``. ``order`` names the order; for ``predicted``
    the caller passes ``orders`` (scene key → object ids), computed by a model, or a
    picklable ``replanner`` (see ``run_one``) that chooses each pick from a new view; for
    ``grasps="predicted"`` it passes ``grasp_sets`` (scene key → object id → grasp) unless
    the replanner supplies them."""
    if workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}")
    store = Store(data)
    keys = store.keys()[:limit] if limit else store.keys()
    if order == "predicted" and orders is None and replanner is None:
        raise ValueError("order 'predicted' needs the model's orders (scene key → object ids) "
                         "or a replanner")
    if grasps == "predicted" and grasp_sets is None and replanner is None:
        raise ValueError("grasps 'predicted' need the model's grasps (scene key → object id → "
                         "grasp)")
    jobs = [(str(store.root), k, list(orders[k]) if orders is not None else order, grasps, seed,
             dict(grasp_sets.get(k, {})) if grasp_sets is not None else
             ({} if grasps == "predicted" else None), replanner) for k in keys]
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc=f"bench-sequence {order}", unit="scene",
               disable=not progress)
    records: list[SceneRecord] = []
    try:
        if workers == 1 or len(jobs) <= 1:
            for job in jobs:
                records.append(run_one(*job))
                bar.update()
        else:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(workers, len(jobs)),
                                     mp_context=context) as pool:
                # map keeps the input order, so the records do not depend on the workers
                for record in pool.map(run_one, *zip(*jobs)):
                    records.append(record)
                    bar.update()
    finally:
        bar.close()
    return {"data": str(store.root), "order": order, "grasps": grasps, "seed": seed,
            "replanned": replanner is not None,
            "workers": workers, "seconds": round(time.perf_counter() - t0, 2),
            **summarise(records), "scenes": [asdict(r) for r in records]}


def table(result: dict) -> str:
    """A markdown table of one benchmark result."""
    rows = [("all", result["overall"])] + list(result["by_objects"].items())
    again = ", re-planned after each pick" if result.get("replanned") else ""
    lines = [f"order {result['order']}{again}, grasps {result['grasps']}",
             "| objects | n | safe | grasp success | removed | mean disturbance |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for name, m in rows:
        lines.append(f"| {name} | {m['n']} | {100 * m['safe_rate']:.0f} % | "
                     f"{100 * m['grasp_success']:.0f} % | {100 * m['objects_removed']:.0f} % | "
                     f"{100 * m['mean_disturbance_m']:.1f} cm |")
    return "\n".join(lines)
