"""Many synthetic scenes: a range of scene indices, in parallel over processes.

Each scene depends only on (seed, index, attempt), so the output is the same for any number of
workers and any split of the index range into shards (``start`` + ``n``): a batch scheduler can
run ranges on many machines. Workers are spawned processes, each with its own PyBullet client.
"""
from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from .catalog import SPLITS
from .generate import make_scene, process_client, write_result
from .grasp_labels import GraspStats, label_scene_dir
from .report import GenerationReport, SceneStats
from .scene_options import SceneOptions


def _generate_one(out: str, seed: int, index: int, objects: tuple[int, int], split: str,
                  grasps: int | None = None, options: SceneOptions = SceneOptions()
                  ) -> tuple[SceneStats, GraspStats | None]:
    """Make and write one scene (with ``grasps`` simulated grasp trials per object, if given);
    only the small statistics travel back to the parent."""
    result = make_scene(seed, index, objects, split, options=options)
    folder = write_result(Path(out), result)
    grasp_stats = None
    if grasps:
        grasp_stats = label_scene_dir(folder, seed, grasps, client=process_client())
    return result.stats(index), grasp_stats


def _check(n: int, objects: tuple[int, int], split: str, workers: int, start: int) -> None:
    if n < 0 or start < 0:
        raise ValueError(f"n and start must be ≥ 0, got n={n}, start={start}")
    if workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {workers}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    if len(objects) != 2 or not 1 <= objects[0] <= objects[1]:
        raise ValueError(f"objects must be (min, max) with 1 ≤ min ≤ max, got {objects}")


def generate_dataset(out: Path, n: int, seed: int, objects: tuple[int, int] = (2, 5),
                     split: str = "train", workers: int = 1, start: int = 0,
                     progress: bool = True, grasps: int | None = None,
                     options: SceneOptions = SceneOptions()) -> GenerationReport:
    """Write scenes ``start`` … ``start + n − 1`` of dataset ``seed`` to ``out/<scene_id>/``
    (ids like ``train-s0-00042``) and report what was made. With ``grasps``, each object also
    gets grasp labels from that many simulated trials (:mod:`sim.grasp_labels`). ``options``:
    how the objects are drawn (:class:`~sim.scene_options.SceneOptions`)."""
    objects = (int(objects[0]), int(objects[1]))
    _check(n, objects, split, workers, start)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    indices = range(start, start + n)
    bar = tqdm(total=n, desc=f"generate {split}", unit="scene", disable=not progress)
    t0 = time.perf_counter()
    stats: list[SceneStats] = []
    grasp_total = GraspStats() if grasps else None

    def collect(one: tuple[SceneStats, GraspStats | None]) -> None:
        stats.append(one[0])
        if grasp_total is not None and one[1] is not None:
            grasp_total.add(one[1])
        bar.update()

    try:
        if workers == 1 or n <= 1:
            for index in indices:
                collect(_generate_one(str(out), seed, index, objects, split, grasps, options))
        else:
            # "spawn": a fresh interpreter per worker, safe even when the caller has threads.
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(workers, n), mp_context=context) as pool:
                futures = [pool.submit(_generate_one, str(out), seed, index, objects, split,
                                       grasps, options) for index in indices]
                for future in as_completed(futures):
                    collect(future.result())
    finally:
        bar.close()
    report = GenerationReport.from_stats(stats, time.perf_counter() - t0, workers)
    return replace(report, grasps=grasp_total)
