"""Full-pipeline time per 640×480 image (features, detection, relations, graph) with the
bundled checkpoints, per relation head, on the bundled sample scenes.

    .venv/bin/python benchmarks/bench_pipeline.py [--scenes DIR] [--repeats 3] [--threads N]
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotator import Store  # noqa: E402
from benchmarks.machine import describe  # noqa: E402
from models.pipeline import Pipeline  # noqa: E402
import sample_scenes  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, default=sample_scenes.path())
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(describe())
    store = Store(args.scenes)
    scenes = [store.load(k)[0] for k in store.keys()]
    print(f"{len(scenes)} scenes from {args.scenes}")
    print(f"{'relations':<10}{'median total ms':>16}{'max':>8}   median per stage (ms)")
    for relations in ("trees", "vmrn", "gvmrn", "gsaged", "geometric"):
        pipe = Pipeline(relations=relations)
        pipe.predict(scenes[0])  # warm-up
        runs = [pipe.predict(s).timings_ms for _ in range(args.repeats) for s in scenes]
        totals = [r["total"] for r in runs]
        stages = {k: statistics.median(r.get(k, 0.0) for r in runs)
                  for k in ("features", "detection", "relations", "graph")}
        stage_text = "  ".join(f"{k} {v:.1f}" for k, v in stages.items())
        print(f"{relations:<10}{statistics.median(totals):>16.1f}{max(totals):>8.1f}   {stage_text}")


if __name__ == "__main__":
    main()
