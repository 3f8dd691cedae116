"""The ``stacklens`` command line: argument parsing only; each command calls a library function.

Heavy packages (viser, pybullet, torch) are imported inside the command that needs them, so
``stacklens validate`` starts instantly.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_serve(args: argparse.Namespace) -> int:
    from .server import serve

    serve(args.scenes, host=args.host, port=args.port)
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from sim.dataset import generate_dataset

    lo, hi = args.objects
    if not 1 <= lo <= hi <= 20:
        print("stacklens generate: --objects MIN MAX needs 1 ≤ MIN ≤ MAX ≤ 20", file=sys.stderr)
        return 2
    report = generate_dataset(args.out, n=args.n, seed=args.seed, objects=(lo, hi),
                              split=args.split, workers=args.workers, start=args.start)
    print(report.summary())
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from annotator import find_scenes, validate_scene

    scenes, problems = find_scenes(args.dir)
    for p in problems:
        print(p)
    n_bad = len(problems)
    for folder in tqdm(scenes, desc="validate", unit="scene", disable=len(scenes) < 50,
                       file=sys.stderr):
        for p in validate_scene(folder):
            tqdm.write(str(p))
            n_bad += 1
    print(f"{len(scenes)} scene(s) checked, {n_bad} problem(s)", file=sys.stderr)
    return 1 if n_bad else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stacklens",
        description="Visualise, label and model grasp order in clutter (manipulation relationships).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("serve", help="start the browser app")
    p.add_argument("--scenes", type=Path, default=None,
                   help="folder of scenes (default: the bundled sample scenes)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080)
    p.set_defaults(func=_cmd_serve)

    p = sub.add_parser("generate", help="generate physics-labelled stacked scenes with PyBullet")
    p.add_argument("--out", type=Path, required=True, help="output folder (one sub-folder per scene)")
    p.add_argument("--n", type=int, required=True, help="number of scenes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--objects", type=int, nargs=2, default=(2, 5), metavar=("MIN", "MAX"),
                   help="objects per scene (default 2 5; up to 20)")
    p.add_argument("--split", choices=("train", "val", "test"), default="train",
                   help="asset split the objects come from (disjoint object sets)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes")
    p.add_argument("--start", type=int, default=0,
                   help="index of the first scene (to shard one dataset over several runs)")
    p.set_defaults(func=_cmd_generate)

    p = sub.add_parser("validate", help="check scenes; one line per problem, non-zero exit if any")
    p.add_argument("dir", type=Path, help="a scene folder or a folder of scenes")
    p.set_defaults(func=_cmd_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
