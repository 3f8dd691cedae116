"""Benchmark the stacked-scene generator: scenes/s for 1 and 2 workers, time per stage and the
pair-class balance. Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_generate.py               # 20 scenes of 2–5 objects
    .venv/bin/python benchmarks/bench_generate.py --objects 6 12 --n 10 --workers 1
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim import generate_dataset  # noqa: E402
from sim.report import machine  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20, help="scenes per run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, nargs=2, default=(2, 5), metavar=("MIN", "MAX"))
    parser.add_argument("--split", default="train")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()

    print(f"machine: {machine()}")
    print(f"scenes: {args.n} × {args.objects[0]}–{args.objects[1]} objects, split {args.split}, "
          f"seed {args.seed}, 640×480 TinyRenderer")
    for workers in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            report = generate_dataset(Path(tmp), args.n, args.seed, tuple(args.objects), args.split,
                                      workers=workers, progress=False)
            size = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file())
        print(f"\n--- workers={workers} ---")
        print(report.summary())
        print(f"disk: {size / args.n / 1024:.0f} KiB/scene")


if __name__ == "__main__":
    main()
