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
                              split=args.split, workers=args.workers, start=args.start,
                              grasps=args.per_object if args.grasps else None)
    print(report.summary())
    return 0


def _cmd_label_grasps(args: argparse.Namespace) -> int:
    from sim.grasp_dataset import label_grasps

    try:
        stats, wall = label_grasps(args.dir, workers=args.workers, per_object=args.per_object,
                                   seed=args.seed, clear_above=not args.as_captured)
    except ValueError as exc:
        print(f"stacklens label-grasps: {exc}", file=sys.stderr)
        return 1
    print(stats.summary(wall, args.workers))
    return 1 if stats.skipped else 0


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


def _command_line() -> str:
    return "stacklens " + " ".join(sys.argv[1:])


def _cmd_train(args: argparse.Namespace) -> int:
    import torch

    from models.loading import bundled
    from models.train import train_detector, train_relations

    if args.what in ("shape", "areas"):
        from .shape_cli import train

        return train(args, _command_line())
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.what == "detector":
        report = train_detector(args.data, args.out, input_kind=args.input, epochs=args.epochs,
                                seed=args.seed, command=_command_line(),
                                limit_minutes=args.limit_minutes)
        reports = [report]
    else:
        detector = args.detector or bundled("detector")
        archs = ("vmrn", "gvmrn", "gsaged") if args.arch == "all" else (args.arch,)
        if len(archs) > 1:
            args.out.mkdir(parents=True, exist_ok=True)
        outs = {a: args.out / f"{a}.pt" if len(archs) > 1 else args.out for a in archs}
        reports = train_relations(args.data, detector, outs, epochs=args.epochs, seed=args.seed,
                                  command=_command_line(), limit_minutes=args.limit_minutes,
                                  depth_geometry=not args.no_depth_geometry)
    for report in reports:
        print(f"saved {report.out} after {report.epochs} epoch(s) in {report.seconds / 60:.1f} "
              f"min, final loss {report.final_loss:.4f}")
    return 0


def _pipeline(args: argparse.Namespace):
    from models.pipeline import Pipeline

    relations = "geometric" if args.geometric else (args.relations or "gsaged")
    use_detector = getattr(args, "boxes", "detected") == "detected"
    detector = (args.detector or "bundled") if use_detector else None
    shape = areas = None
    if getattr(args, "shape", False):  # predict: the 3D stage unless --no-shape
        from .shape_cli import shape_checkpoints

        shape, areas = shape_checkpoints(args)
    return Pipeline(detector=detector, relations=relations, shape=shape, areas=areas)


def _cmd_eval(args: argparse.Namespace) -> int:
    if args.what in ("shape", "areas"):
        from .shape_cli import evaluate

        return evaluate(args)
    from annotator import Store
    from models.evaluate import evaluate_relations

    result = evaluate_relations(Store(args.data[0]), _pipeline(args), boxes=args.boxes, limit=args.limit)
    print(result.table())
    if args.json:
        from annotator.atomic import write_json_atomic

        write_json_atomic(args.json, result.metrics)
        print(f"wrote {args.json}")
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    import json

    from annotator import load_labels, load_scene

    scene = load_scene(args.scene_dir)
    labels = load_labels(args.scene_dir, scene.camera) if args.boxes == "gt" else None
    pred = _pipeline(args).predict(scene, labels)
    data = {"scene": scene.id, **pred.to_dict()}
    names = {i: f"{c} #{i}" for i, c in zip(pred.object_ids, pred.categories)}
    print("order: " + " → ".join(names[i] for i in pred.order))
    for r in pred.graph.relations:
        print(f"  {names[r.child]} rests on {names[r.parent]}")
    print(f"{pred.timings_ms['total']:.0f} ms")
    if pred.shapes:
        from .shape_cli import print_shapes

        print_shapes(pred, names)
    if args.json:
        from annotator.atomic import write_json_atomic

        write_json_atomic(args.json, data)
    else:
        print(json.dumps(data, indent=2))
    return 0


def _model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--detector", type=Path, default=None,
                   help="detector checkpoint (default: the bundled one)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--relations", default=None,
                       help="relation checkpoint, or a bundled head: vmrn, gvmrn, gsaged (default)")
    group.add_argument("--geometric", action="store_true",
                       help="use the geometric RGB-D baseline instead of a learned head")
    p.add_argument("--boxes", choices=("gt", "detected"), default="detected",
                   help="boxes fed to the relation stage (default: detected)")


def build_parser() -> argparse.ArgumentParser:
    from . import shape_cli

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
    p.add_argument("--grasps", action="store_true",
                   help="also label grasps by simulated trials with a floating Panda hand")
    p.add_argument("--per-object", type=int, default=12,
                   help="with --grasps: simulated grasp trials per object (default 12)")
    p.set_defaults(func=_cmd_generate)

    p = sub.add_parser("label-grasps", help="label grasps of synthetic scenes by simulated "
                                            "trials with a floating Panda hand")
    p.add_argument("dir", type=Path, help="a synthetic scene folder or a folder of them")
    p.add_argument("--workers", type=int, default=1, help="parallel processes")
    p.add_argument("--per-object", type=int, default=12,
                   help="simulated grasp trials per object (default 12)")
    p.add_argument("--seed", type=int, default=0, help="candidate sampling seed")
    p.add_argument("--as-captured", action="store_true",
                   help="try each object in the scene as captured; by default the objects "
                        "resting on it are removed first, as in the grasp order")
    p.set_defaults(func=_cmd_label_grasps)

    p = sub.add_parser("train", help="train the detector or a relation head on generated scenes")
    p.add_argument("what", choices=("detector", "relations", "shape", "areas"))
    p.add_argument("--data", type=Path, required=True, help="folder of training scenes")
    p.add_argument("--out", type=Path, required=True, help="checkpoint to write")
    p.add_argument("--arch", choices=("vmrn", "gvmrn", "gsaged", "all"), default="vmrn",
                   help="relation head; 'all' trains the three on features pooled once, "
                        "writing OUT/<arch>.pt")
    p.add_argument("--input", choices=("rgb", "rgbd"), default="rgb", help="detector input")
    p.add_argument("--detector", type=Path, default=None,
                   help="detector whose features the relation head pools (default: bundled)")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--no-depth-geometry", action="store_true",
                   help="relation heads: 2D box geometry only, no 3D descriptors from the depth image")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--limit-minutes", type=float, default=None,
                   help="stop after the epoch that passes this wall time")
    shape_cli.add_train_options(p)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("eval", help="evaluate relation models with the reference metrics")
    p.add_argument("what", choices=("relations", "shape", "areas"))
    p.add_argument("--data", type=Path, required=True, nargs="+",
                   help="folder(s) of labelled scenes (relations: one)")
    _model_options(p)
    shape_cli.add_eval_options(p)
    p.add_argument("--json", type=Path, default=None, help="write the metrics here")
    p.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("predict", help="predict objects, relations and the grasp order of a scene")
    p.add_argument("scene_dir", type=Path)
    _model_options(p)
    p.add_argument("--json", type=Path, default=None, help="write the prediction here")
    shape_cli.add_predict_options(p)
    p.set_defaults(func=_cmd_predict)

    p = sub.add_parser("validate", help="check scenes; one line per problem, non-zero exit if any")
    p.add_argument("dir", type=Path, help="a scene folder or a folder of scenes")
    p.set_defaults(func=_cmd_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from annotator import FormatError, RelationError

    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except (FormatError, RelationError) as exc:
        print(f"stacklens {args.command}: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:
        from models.checkpoint import CheckpointError

        if isinstance(exc, CheckpointError):
            print(f"stacklens {args.command}: {exc}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
