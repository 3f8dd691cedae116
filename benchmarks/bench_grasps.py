"""Benchmark simulated grasp labelling: trials/s, candidates/s and the share of objects with at
least one grasp, on a freshly generated set (and optionally on a copy of the sample scenes).
Prints figures; asserts nothing. Also prints user CPU seconds, since a shared machine's wall
clock says more about the neighbours than about the code.

    .venv/bin/python benchmarks/bench_grasps.py                      # 6 scenes of 2–5 objects
    .venv/bin/python benchmarks/bench_grasps.py --n 10 --workers 1 2 --samples
"""
from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim import generate_dataset  # noqa: E402
from sim.grasp_dataset import label_grasps  # noqa: E402
from sim.report import machine  # noqa: E402

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + kids.ru_utime


def _run(name: str, folder: Path, workers: int, per_object: int, seed: int) -> None:
    cpu0 = _cpu_seconds()
    stats, wall = label_grasps(folder, workers=workers, per_object=per_object, seed=seed,
                               progress=False)
    cpu = _cpu_seconds() - cpu0
    print(f"\n--- {name}, workers={workers}, {per_object} trials/object ---")
    print(stats.summary(wall, workers))
    print(f"{stats.candidates / wall:.1f} candidates/s overall; user CPU {cpu:.1f} s "
          f"({stats.trials / max(cpu, 1e-9):.1f} trials per CPU second)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=6, help="generated scenes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, nargs=2, default=(2, 5), metavar=("MIN", "MAX"))
    parser.add_argument("--split", default="val")
    parser.add_argument("--per-object", type=int, default=12)
    parser.add_argument("--workers", type=int, nargs="+", default=[1])
    parser.add_argument("--samples", action="store_true", help="also the bundled sample scenes")
    args = parser.parse_args()

    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "generated"
        generate_dataset(data, args.n, args.seed, tuple(args.objects), args.split,
                         progress=False)
        name = (f"{args.n} generated scenes ({args.split}, {args.objects[0]}–{args.objects[1]} "
                f"objects, seed {args.seed})")
        for workers in args.workers:
            _run(name, data, workers, args.per_object, args.seed)
        if args.samples:
            copy = Path(tmp) / "samples"
            shutil.copytree(SAMPLES, copy, ignore=shutil.ignore_patterns("*.py", "*.md",
                                                                          "__pycache__"))
            for workers in args.workers:
                _run("sample_scenes (copy)", copy, workers, args.per_object, 0)


if __name__ == "__main__":
    main()
