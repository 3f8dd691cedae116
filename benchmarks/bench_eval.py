"""Benchmark the evaluation API the app uses: a first evaluation of a folder, the same again
from the per-scene cache, after one label edit (only that scene runs again), and how long a
cancel takes to stop the run. Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_eval.py                       # sample scenes, detector + GSAGED
    .venv/bin/python benchmarks/bench_eval.py --boxes gt --geometric
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

import sample_scenes  # noqa: E402
from annotator import Labels, Store, load_labels, save_labels  # noqa: E402
from models.evaluate import EvalCache, evaluate_relations, models_key  # noqa: E402
from models.pipeline import Pipeline  # noqa: E402
from benchmarks.machine import describe  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=sample_scenes.path())
    parser.add_argument("--boxes", choices=("gt", "detected"), default="detected")
    parser.add_argument("--geometric", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    relations = "geometric" if args.geometric else "gsaged"
    detector = "bundled" if args.boxes == "detected" else None
    pipeline = Pipeline(detector=detector, relations=relations)
    key = models_key(detector, relations)
    print(f"machine: {describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "scenes"
        shutil.copytree(args.data, root)
        store = Store(root)
        cache = EvalCache()
        print(f"{len(store)} scenes, {args.boxes} boxes, {relations}, {args.threads} threads")
        for name in ("first run", "cached", "after one edit"):
            if name == "after one edit":
                edited = store.keys()[0]
                labels = load_labels(root / edited)
                save_labels(root / edited, Labels(labels.objects, labels.relations, "reviewed"))
            t = time.perf_counter()
            ticks: list[float] = []
            result = evaluate_relations(store, pipeline, args.boxes, progress=False, cache=cache,
                                        models=key, on_progress=lambda d, n: ticks.append(
                                            time.perf_counter()))
            dt = time.perf_counter() - t
            gaps = [b - a for a, b in zip([t] + ticks, ticks)]
            print(f"{name:>15}: {dt:7.2f} s  (longest gap between progress updates "
                  f"{max(gaps):.2f} s)   IA {result.metrics['IA']:.3f}")
        cancel = threading.Event()
        started = threading.Event()
        stopped: list[float] = []
        worker = threading.Thread(target=lambda: (evaluate_relations(
            store, pipeline, args.boxes, progress=False, cancel=cancel,
            on_scene=lambda r: started.set()), stopped.append(time.perf_counter())))
        worker.start()
        started.wait()
        t = time.perf_counter()
        cancel.set()
        worker.join()
        print(f"{'cancel':>15}: stopped {stopped[0] - t:.2f} s after the cancel "
              "(the scene in flight finishes)")


if __name__ == "__main__":
    main()
