"""Grasp labels for a folder of synthetic scenes, in parallel over processes (one PyBullet client
per worker). Each scene's labels depend only on the scene and the seed, so the output is the
same for any number of workers."""
from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from tqdm import tqdm

from annotator import FormatError, find_scenes

from .generate import process_client
from .grasp_labels import PER_OBJECT, GraspStats, label_scene_dir


def _label_one(folder: str, seed: int, per_object: int, clear_above: bool) -> GraspStats:
    """One scene's statistics; a scene that cannot be labelled is reported, not fatal."""
    try:
        return label_scene_dir(Path(folder), seed, per_object, process_client(), clear_above)
    except (ValueError, FormatError) as exc:
        return GraspStats(skipped=[str(exc)])


def label_grasps(root: Path, workers: int = 1, per_object: int = PER_OBJECT, seed: int = 0,
                 progress: bool = True, clear_above: bool = True) -> tuple[GraspStats, float]:
    """Label every scene below ``root`` (a scene folder or a folder of scenes); returns the
    summed statistics and the wall time in seconds. ``clear_above``: see
    :func:`sim.grasp_labels.label_scene`."""
    if workers < 1 or per_object < 1:
        raise ValueError(f"workers and per_object must be ≥ 1, got {workers}, {per_object}")
    scenes, problems = find_scenes(Path(root))
    if problems:
        raise ValueError("; ".join(str(p) for p in problems))
    total = GraspStats()
    bar = tqdm(total=len(scenes), desc="label grasps", unit="scene", disable=not progress)
    t0 = time.perf_counter()
    try:
        if workers == 1 or len(scenes) <= 1:
            for folder in scenes:
                total.add(_label_one(str(folder), seed, per_object, clear_above))
                bar.set_postfix(trials=total.trials, ok=total.successes)
                bar.update()
        else:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(workers, len(scenes)),
                                     mp_context=context) as pool:
                futures = [pool.submit(_label_one, str(f), seed, per_object, clear_above)
                           for f in scenes]
                for future in as_completed(futures):
                    total.add(future.result())
                    bar.set_postfix(trials=total.trials, ok=total.successes)
                    bar.update()
    finally:
        bar.close()
    return total, time.perf_counter() - t0
