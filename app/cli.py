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

    if args.models is not None and not args.models.is_dir():
        print(f"stacklens serve: --models {args.models}: not a folder", file=sys.stderr)
        return 2
    if args.folder is not None and args.scenes is not None and args.folder != args.scenes:
        print(f"stacklens serve: two scene folders ({args.folder} and --scenes "
              f"{args.scenes}): give one", file=sys.stderr)
        return 2
    serve(args.scenes or args.folder, host=args.host, port=args.port, user=args.user,
          models=args.models)
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from sim.dataset import generate_dataset
    from sim.scene_options import SceneOptions

    lo, hi = args.objects
    if not 1 <= lo <= hi <= 20:
        print("stacklens generate: --objects MIN MAX needs 1 ≤ MIN ≤ MAX ≤ 20", file=sys.stderr)
        return 2
    try:  # SceneOptions checks its own fields; the CLI only names the flag
        options = SceneOptions(balanced=args.balanced, lone_any_category=args.lone_any_category,
                               size_stretch=args.size_stretch)
    except ValueError as exc:
        print(f"stacklens generate: --size-stretch: {exc}", file=sys.stderr)
        return 2
    report = generate_dataset(args.out, n=args.n, seed=args.seed, objects=(lo, hi),
                              split=args.split, workers=args.workers, start=args.start,
                              grasps=args.per_object if args.grasps else None, options=options)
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

    if args.what not in ("relations", "shape", "areas", "classifier", "merge", "grasps",
                         "join-gate"):
        if len(args.data) > 1:
            print(f"stacklens train {args.what}: --data takes one folder", file=sys.stderr)
            return 2
        args.data = args.data[0]

    from models.loading import bundled
    from models.train import train_detector, train_relations

    if args.what in ("shape", "areas"):
        from .shape_cli import train

        return train(args, _command_line())
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.what == "grasps":
        return _train_grasps(args)
    if args.what == "join-gate":
        return _train_join_gate(args)
    if args.what == "classifier":
        from models.loading import join_gate_path
        from models.train_classifier import train_classifier

        reports = [train_classifier(args.data, args.out, epochs=args.epochs, seed=args.seed,
                                    command=_command_line(), limit_minutes=args.limit_minutes,
                                    balance=args.balance, jitter=args.jitter,
                                    merge=None if args.merge in (None, "none") else
                                    Path(args.merge), init=args.init, crop_px=args.crop_px,
                                    join_gate=join_gate_path(args.join_gate),
                                    **({"lr": args.lr} if args.lr is not None else {}))]
    elif args.what == "merge":
        from models.train_merge import train_merge

        reports = [train_merge(args.data, args.out, epochs=args.epochs, seed=args.seed,
                               command=_command_line())]
    elif args.what == "segmenter":
        from models.train_segmenter import train_segmenter

        reports = [train_segmenter(args.data, args.out, epochs=args.epochs, seed=args.seed,
                                   command=_command_line(), limit_minutes=args.limit_minutes)]
    elif args.what == "detector":
        report = train_detector(args.data, args.out, input_kind=args.input, epochs=args.epochs,
                                seed=args.seed, command=_command_line(),
                                limit_minutes=args.limit_minutes)
        reports = [report]
    elif args.arch == "trees":
        return _train_trees(args)
    else:
        detector = args.detector or bundled("detector")
        arch = args.arch or "vmrn"
        if arch not in ("vmrn", "gvmrn", "gsaged", "all"):
            print(f"stacklens train relations: --arch {arch} is a grasp network", file=sys.stderr)
            return 2
        archs = ("vmrn", "gvmrn", "gsaged") if arch == "all" else (arch,)
        if len(archs) > 1:
            args.out.mkdir(parents=True, exist_ok=True)
        outs = {a: args.out / f"{a}.pt" if len(archs) > 1 else args.out for a in archs}
        objects = None if args.objects == "detector" else \
            (bundled("classifier") if args.objects in (None, "bundled") else Path(args.objects))
        reports = train_relations(args.data, detector, outs, epochs=args.epochs, seed=args.seed,
                                  command=_command_line(), limit_minutes=args.limit_minutes,
                                  depth_geometry=not args.no_depth_geometry,
                                  objects_path=objects, near_dm=args.near_dm)
    for report in reports:
        if not report.wrote:  # a torchrun rank > 0: rank 0 saved and reports
            continue
        print(f"saved {report.out} after {report.epochs} epoch(s) in {report.seconds / 60:.1f} "
              f"min, final loss {report.final_loss:.4f}")
    return 0


def _train_join_gate(args: argparse.Namespace) -> int:
    """``train join-gate``: step 5's gate on the candidate joins of the training scenes, cut
    with the bundled (or ``--objects``) crop classifier's segment settings and ``--merge``."""
    from annotator import FormatError
    from models.checkpoint import CheckpointError
    from models.train_join_gate import train_join_gate
    from models.train_trees import load_segments
    from models.loading import bundled

    objects = bundled("classifier") if args.objects in (None, "bundled") else Path(args.objects)
    try:
        classifier, merge_net = load_segments(objects, args.merge or "bundled")
    except CheckpointError as exc:
        print(f"stacklens train join-gate: {exc}", file=sys.stderr)
        return 2
    if merge_net is None:
        print("stacklens train join-gate: the gate judges the learned merge's segments; "
              "--merge none (the rule merge) is not supported", file=sys.stderr)
        return 2
    try:
        summary = train_join_gate(list(args.data), args.out, classifier.config.segments,
                                  merge_net, seed=args.seed, command=_command_line())
    except (ValueError, FormatError) as exc:  # e.g. scenes without a false join to learn from
        print(f"stacklens train join-gate: {exc}", file=sys.stderr)
        return 2
    print(f"saved {args.out}: {summary['candidates']} candidate joins in {summary['scenes']} "
          f"scenes, {summary['false_joins']} of them false, {summary['seconds'] / 60:.1f} min")
    return 0


def _train_trees(args: argparse.Namespace) -> int:
    """``train relations --arch trees``: boosted trees on the 3D pair descriptors, fitted on
    the labelled objects and on the bundled depth segments matched to them."""
    from models.checkpoint import CheckpointError
    from models.loading import bundled
    from models.train_trees import TreeConfig, train_relation_trees

    if args.objects == "detector":
        print("stacklens train relations --arch trees: --objects: the trees learn from masks: "
              "a crop classifier checkpoint, 'bundled' or 'none' (labelled objects only)",
              file=sys.stderr)
        return 2
    objects = None if args.objects == "none" else (
        bundled("classifier") if args.objects in (None, "bundled") else Path(args.objects))
    defaults = TreeConfig()
    config = TreeConfig(max_iter=args.trees or defaults.max_iter,
                        max_leaf_nodes=args.leaves or defaults.max_leaf_nodes,
                        near_dm=defaults.near_dm if args.near_dm is None else args.near_dm,
                        read_categories=not args.no_categories,
                        second_pass=args.second_pass or args.second_rounds is not None,
                        second_max_iter=args.second_rounds)
    try:
        report = train_relation_trees(args.data, args.out, config, seed=args.seed,
                                      command=_command_line(), objects_path=objects,
                                      merge=args.merge or "bundled", join_gate=args.join_gate)
    except CheckpointError as exc:  # --objects or --join-gate is not the right checkpoint
        print(f"stacklens train relations --arch trees: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # no related pairs in the data
        print(f"stacklens train relations: {exc}", file=sys.stderr)
        return 1
    print(f"saved {report.out}: {report.epochs} boosting rounds in {report.seconds / 60:.1f} min, "
          f"training log-loss {report.final_loss:.4f}")
    return 0


def _train_grasps(args: argparse.Namespace) -> int:
    from models.grasp_nets import ARCHS
    from models.grasp_train import train_grasps

    arch = args.arch or "grconvnet"
    if arch not in ARCHS:
        print(f"stacklens train grasps: --arch: expected one of {', '.join(ARCHS)}", file=sys.stderr)
        return 2
    try:
        report = train_grasps(args.data, args.out, arch=arch, epochs=args.epochs, seed=args.seed,
                              channels=args.channels, input_size=args.input_size,
                              command=_command_line(), limit_minutes=args.limit_minutes,
                              grasp_pixels_only=args.grasp_pixels_only, init=args.init,
                              lr=args.lr if args.lr is not None else 1e-3)
    except ValueError as exc:  # no grasp labels in the data
        print(f"stacklens train grasps: {exc}", file=sys.stderr)
        return 1
    print(f"saved {report.out} after {report.epochs} epoch(s) in {report.seconds / 60:.1f} min, "
          f"final loss {report.final_loss:.4f}")
    return 0


def _grasp_predictor(args: argparse.Namespace):
    """The grasp network of ``eval grasps`` with its post-processing options."""
    from models.grasp_maps import PostprocessConfig
    from models.grasp_predict import DEFAULT_GRASPS, GraspPredictor

    jaw = {} if args.jaw == "hand" else {"jaw_m": None}
    post = PostprocessConfig(blur_angle_vectors=args.angle_blur == "vectors")
    return GraspPredictor.load(args.model or DEFAULT_GRASPS, views=args.views, post=post, **jaw)


def _eval_grasps(args: argparse.Namespace) -> int:
    from annotator import Store
    from models.grasp_eval import evaluate_grasps

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.sim:
        return _eval_grasps_sim(args)
    metrics = evaluate_grasps(Store(args.data[0]), _grasp_predictor(args), limit=args.limit,
                              select=args.select)
    metrics["jaw"], metrics["angle_blur"] = args.jaw, args.angle_blur
    fmt = lambda v: "—" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    print(f"{metrics['arch']} (top-1: {metrics['select']}): top-1 accuracy per image "
          f"{fmt(metrics['accuracy_image'])}, "
          f"per object {fmt(metrics['accuracy_object'])} ({metrics['n']} images, "
          f"{metrics['n_objects']} objects, {metrics['ms_per_image'] or 0:.1f} ms/image)")
    print("per object by category: " + ", ".join(
        f"{name} {row['correct']}/{row['n']}" for name, row in metrics["by_category"].items()))
    if args.json:
        from annotator.atomic import write_json_atomic

        write_json_atomic(args.json, metrics)
        print(f"wrote {args.json}")
    return 0


def _eval_grasps_sim(args: argparse.Namespace) -> int:
    from annotator import Store

    from .grasp_sim_eval import simulate_top1

    metrics = simulate_top1(Store(args.data[0]), _grasp_predictor(args), limit=args.limit)
    pct = lambda v: "—" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    print(f"{metrics['arch']}: simulated top-1 grasp success {pct(metrics['sim_success'])} "
          f"({metrics['successes']}/{metrics['n']} objects in {metrics['n_scenes']} scenes; "
          f"failures {metrics['failures'] or 'none'}); fitted to the hand "
          f"{pct(metrics['sim_success_fitted'])} ({metrics['successes_fitted']}/{metrics['n']}; "
          f"failures {metrics['failures_fitted'] or 'none'}); "
          f"{metrics['ms_per_object'] or 0:.0f} ms/object")
    if metrics["graspable"] is not None:
        print(f"on the {metrics['graspable']} objects with a labelled grasp: top-1 "
              f"{pct(metrics['sim_success_graspable'])}, fitted "
              f"{pct(metrics['sim_success_fitted_graspable'])}")
        for name, row in metrics["rectangle_vs_sim"].items():
            print(f"  rectangle metric against the simulation ({name}): matched a label and "
                  f"held {row['matched_held']}, matched but dropped {row['matched_dropped']}, "
                  f"missed every label but held {row['missed_held']}, missed and dropped "
                  f"{row['missed_dropped']}")
    if args.json:
        from annotator.atomic import write_json_atomic

        write_json_atomic(args.json, metrics)
        print(f"wrote {args.json}")
    return 0


def _pipeline(args: argparse.Namespace):
    from models.pipeline import Pipeline

    from models.loading import DEFAULT_RELATIONS

    relations = "geometric" if args.geometric else (args.relations or DEFAULT_RELATIONS)
    use_detector = getattr(args, "boxes", "detected") == "detected"
    detector = (args.detector or "bundled") if use_detector else None
    grasps = getattr(args, "grasps", None)
    shape = areas = None
    if getattr(args, "shape", False):  # predict: the 3D stage unless --no-shape
        from .shape_cli import shape_checkpoints

        shape, areas = shape_checkpoints(args)
    merge = getattr(args, "merge", None) or "bundled"
    return Pipeline(detector=detector, relations=relations,
                    grasps=None if grasps in (None, "none") else grasps, shape=shape, areas=areas,
                    merge=merge, split_creases=not getattr(args, "no_split", False),
                    final_merge=not getattr(args, "no_final_merge", False),
                    join_gate=getattr(args, "join_gate", None) or "bundled")


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .shape_cli import calibrate

    return calibrate(args)


def _cmd_ensemble(args: argparse.Namespace) -> int:
    from models.checkpoint import CheckpointError
    from models.classifier_ensemble import combine_classifiers

    try:
        combine_classifiers(args.classifiers, args.out, test_time_flip=not args.no_flip,
                            command=_command_line())
    except (CheckpointError, OSError) as exc:
        print(f"stacklens ensemble: {exc}", file=sys.stderr)
        return 1
    print(f"saved {args.out}: {len(args.classifiers)} classifiers, mirror pass "
          f"{'off' if args.no_flip else 'on'}")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    if args.what == "grasps":
        return _eval_grasps(args)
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
    if args.per_scene:
        import json

        from annotator.atomic import write_bytes_atomic

        lines = "".join(json.dumps(line) + "\n" for line in result.per_scene_lines())
        write_bytes_atomic(args.per_scene, lines.encode())
        print(f"wrote {args.per_scene}")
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
    for i, gs in (pred.grasps or {}).items():
        pose = gs[0].pose if gs else None
        fit = gs[0].fit if gs else None
        print(f"  grasp {names[i]}: " + (f"at {', '.join(f'{v:.3f}' for v in pose.position)} m, "
                                         f"opening {100 * pose.opening_m:.1f} cm" if pose else
                                         (gs[0].lift_error if gs else "not visible"))
              + (f"; {fit.summary()}" if fit is not None else ""))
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


def _cmd_bench_sequence(args: argparse.Namespace) -> int:
    from annotator.atomic import write_json_atomic
    from sim.sequence_bench import bench_sequence, table

    from sim.arm import ArmConfig

    orders = grasp_sets = replanner = None
    if args.replan:
        from functools import partial

        from .replanned_order import bench_replanner

        if args.order != "predicted":
            print("stacklens bench-sequence: --replan re-plans the model's order after each "
                  f"pick, so it needs --order predicted (got --order {args.order})",
                  file=sys.stderr)
            return 2
        replanner = partial(bench_replanner, grasps=args.grasps == "predicted",
                            max_opening=2 * ArmConfig().stroke_m)
    elif "predicted" in (args.order, args.grasps):  # one pass of the bundled models for both
        from .predicted_order import predicted_plans

        orders, grasp_sets = predicted_plans(args.data, limit=args.limit,
                                             grasps=args.grasps == "predicted",
                                             max_opening=2 * ArmConfig().stroke_m)
        orders = orders if args.order == "predicted" else None
        grasp_sets = grasp_sets or None
    result = bench_sequence(args.data, args.order, args.grasps, workers=args.workers,
                            seed=args.seed, orders=orders, limit=args.limit,
                            grasp_sets=grasp_sets, replanner=replanner)
    print(table(result))
    if args.json:
        write_json_atomic(args.json, result)
        print(f"wrote {args.json}")
    return 0


def _grasp_views(text: str) -> int:
    from models.grasp_input import TEST_TIME_VIEWS

    views = int(text) if text.strip().isdigit() else 0
    if not 1 <= views <= len(TEST_TIME_VIEWS):
        raise argparse.ArgumentTypeError(f"expected a whole number from 1 to "
                                         f"{len(TEST_TIME_VIEWS)}, got {text!r}")
    return views


def _model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--detector", type=Path, default=None,
                   help="object model checkpoint: a crop classifier (depth segments), a "
                        "segmenter or a box detector (default: the bundled one)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--relations", default=None,
                       help="relation checkpoint, or a bundled head: vmrn, gvmrn, gsaged, trees (default)")
    group.add_argument("--geometric", action="store_true",
                       help="use the geometric RGB-D baseline instead of a learned head")
    p.add_argument("--boxes", choices=("gt", "detected"), default="detected",
                   help="boxes fed to the relation stage (default: detected)")
    p.add_argument("--merge", default=None, metavar="CKPT|none",
                   help="the depth segments' learned merge step (default: the bundled one); "
                        "'none' uses the rule merge")
    p.add_argument("--no-split", action="store_true",
                   help="depth segments: do not split segments along concave creases "
                        "(step 4, on by default with the learned merge)")
    p.add_argument("--no-final-merge", action="store_true",
                   help="depth segments: skip the learned merge's second look at the final "
                        "segments (step 6, on by default with the learned merge)")
    p.add_argument("--join-gate", default=None, metavar="CKPT|none",
                   help="depth segments: the gate of step 5, the join across an occluder "
                        "(default: the bundled one); 'none' joins every candidate behind a "
                        "common occluder, as before the gate")


# -- import / export / agreement (dataset formats; annotator.formats, models.agreement) ----------
def _progress(desc: str):
    from tqdm import tqdm

    return lambda items, total: tqdm(items, total=total, desc=desc, unit="scene",
                                     disable=total < 20, file=sys.stderr)


def _print_report(report, verb: str) -> int:
    for line in report.lines():
        print(line)
    print(report.summary(verb), file=sys.stderr)
    return report.exit_code


def _cmd_import(args: argparse.Namespace) -> int:
    from annotator import FormatError
    from annotator.formats import import_regrad, import_rgbd, import_vmrd

    if args.format != "rgbd" and (args.depth_scale is not None or args.every is not None):
        print("stacklens import: --depth-scale and --every apply to rgbd only", file=sys.stderr)
        return 2
    progress = _progress(f"import {args.format}")
    try:
        if args.format == "vmrd":
            report = import_vmrd(args.src, args.out, progress)
        elif args.format == "regrad":
            report = import_regrad(args.src, args.out, progress)
        else:
            report = import_rgbd(args.src, args.out, depth_scale=args.depth_scale or 1000.0,
                                 every=args.every or 1, progress=progress)
    except FormatError as exc:  # SRC is not that format at all, or a bad option: nothing done
        print(f"stacklens import: {exc}", file=sys.stderr)
        return 2
    return _print_report(report, "imported")


def _cmd_export(args: argparse.Namespace) -> int:
    from annotator import FormatError
    from annotator.formats import export_coco, export_vmrd

    export = export_vmrd if args.format == "vmrd" else export_coco
    try:
        report = export(args.src, args.out, _progress(f"export {args.format}"))
    except FormatError as exc:
        print(f"stacklens export: {exc}", file=sys.stderr)
        return 2
    return _print_report(report, "exported")


def _cmd_agreement(args: argparse.Namespace) -> int:
    from annotator import FormatError
    from models.agreement import agreement

    try:
        result = agreement(args.dir_a, args.dir_b)
    except FormatError as exc:
        print(f"stacklens agreement: {exc}", file=sys.stderr)
        return 2
    print(result.table())
    for problem in result.problems:
        print(problem, file=sys.stderr)
    if args.json:
        from annotator.atomic import write_json_atomic

        write_json_atomic(args.json, result.to_dict())
        print(f"wrote {args.json}", file=sys.stderr)
    return 1 if result.problems else 0


def _add_format_commands(sub) -> None:
    p = sub.add_parser("import", help="convert a VMRD, REGRAD or RGB-D capture folder into scenes")
    p.add_argument("format", choices=("vmrd", "regrad", "rgbd"))
    p.add_argument("src", type=Path, help="the dataset folder (VMRD root, REGRAD split, capture)")
    p.add_argument("--out", type=Path, required=True, help="folder of scenes to write (only there)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="rgbd: depth units per metre (default 1000, i.e. millimetres)")
    p.add_argument("--every", type=int, default=None, help="rgbd: import every K-th frame")
    p.set_defaults(func=_cmd_import)

    p = sub.add_parser("export", help="write scenes as a VMRD folder or a COCO detection dataset")
    p.add_argument("format", choices=("vmrd", "coco"))
    p.add_argument("src", type=Path, help="a scene folder or a folder of scenes")
    p.add_argument("--out", type=Path, required=True, help="folder to write")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("agreement", help="compare two labellings of the same scenes")
    p.add_argument("dir_a", type=Path)
    p.add_argument("dir_b", type=Path)
    p.add_argument("--json", type=Path, default=None, help="write the scores here")
    p.set_defaults(func=_cmd_agreement)
# -- end of import / export / agreement ---------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from . import shape_cli

    parser = argparse.ArgumentParser(
        prog="stacklens",
        description="Visualise, label and model grasp order in clutter (manipulation relationships).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("serve", help="start the browser app")
    p.add_argument("folder", type=Path, nargs="?", default=None, metavar="DIR",
                   help="folder of scenes, as --scenes")
    p.add_argument("--scenes", type=Path, default=None,
                   help="folder of scenes (default: the bundled sample scenes)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--models", type=Path, default=None,
                   help="folder of further checkpoints (*.pt) offered in the Model tab")
    p.add_argument("--user", default=None,
                   help="your name, written as updated_by into the labels you edit")
    p.set_defaults(func=_cmd_serve)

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
    p.add_argument("--balanced", action="store_true",
                   help="draw object categories uniformly instead of by catalog weight")
    p.add_argument("--lone-any-category", action="store_true",
                   help="a scene of one object may hold any category; by default it is a wide "
                        "base (box, book, plate, bowl, tray), as the first object of a pile is. "
                        "With --objects 1 1 --balanced: isolated objects of every category")
    p.add_argument("--size-stretch", type=float, default=0.0, metavar="S",
                   help="multiply each size of each object (box sides, radii, heights, mesh "
                        "axes) by its own factor from U(1-S, 1+S), e.g. 0.2, so shapes vary "
                        "beyond the catalog's variants (default 0: the variants as they are)")
    p.set_defaults(func=_cmd_generate)

    p = sub.add_parser("train", help="train the crop classifier of the depth segments, their "
                                     "learned merge step, their join gate, the segmenter, the box detector, a relation head, a grasp "
                                     "network or a 3D shape network on generated scenes")
    p.add_argument("what", choices=("classifier", "merge", "segmenter", "detector", "relations",
                                    "grasps", "shape", "areas", "join-gate"))
    p.add_argument("--data", type=Path, required=True, nargs="+",
                   help="folder of training scenes (classifier, merge, relations, shape, areas: one or "
                        "more, e.g. 2–5 and 6–12 object scenes)")
    p.add_argument("--out", type=Path, required=True, help="checkpoint to write")
    p.add_argument("--arch", choices=("vmrn", "gvmrn", "gsaged", "all", "trees", "grconvnet",
                                      "ggcnn"),
                   default=None,
                   help="relation head (default vmrn; 'all' trains the three on features pooled "
                        "once, writing OUT/<arch>.pt; 'trees': boosted trees on the 3D pair "
                        "descriptors) or grasp network (default grconvnet)")
    p.add_argument("--trees", type=int, default=None, metavar="N",
                   help="relation trees: boosting rounds (default 150)")
    p.add_argument("--leaves", type=int, default=None, metavar="L",
                   help="relation trees: leaves per tree (default 63)")
    p.add_argument("--no-categories", action="store_true",
                   help="relation trees: do not read the objects' categories (geometry only)")
    p.add_argument("--second-pass", action="store_true",
                   help="relation trees: a second pass of trees reads each pair again with the "
                        "first pass's answers for the rest of the scene (does either object "
                        "rest on or hold up a third?)")
    p.add_argument("--second-rounds", type=int, default=None, metavar="N",
                   help="relation trees: the second pass's boosting rounds (default: --trees)")
    p.add_argument("--channels", type=int, default=None,
                   help="grasps: GR-ConvNet width (default 16, or the init's; a larger width "
                        "with --init widens the init, keeping what it computes)")
    p.add_argument("--input-size", type=int, default=None,
                   help="grasps: network input pixels (default 160; with --init, the init's)")
    p.add_argument("--grasp-pixels-only", action="store_true",
                   help="grasps: angle and width losses on grasp pixels only (not the reference)")
    p.add_argument("--lr", type=float, default=None,
                   help="grasps, classifier: the learning rate at the start of the cosine "
                        "schedule (default 1e-3 for grasps, 2e-3 for the classifier; lower for "
                        "fine-tuning with --init)")
    p.add_argument("--input", choices=("rgb", "rgbd"), default="rgb", help="detector input")
    p.add_argument("--detector", type=Path, default=None,
                   help="detector whose features the relation head pools (default: bundled)")
    p.add_argument("--objects", default=None, metavar="CKPT|detector",
                   help="relation heads: the crop classifier whose depth segments (with their "
                        "masks), matched to the labels, are the online examples (default: the "
                        "bundled one); 'detector' uses the box detector's detections instead; "
                        "'none' (trees only): the labelled objects alone; join-gate: the crop "
                        "classifier whose segment settings cut the scenes")
    p.add_argument("--near-dm", type=float, default=None, metavar="DM",
                   help="relation heads: score only pairs whose objects come closer than DM "
                        "decimetres (1.0 = the descriptor's 10 cm clip); the others are no "
                        "relation (default: score every pair; trees: 1.0)")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--no-depth-geometry", action="store_true",
                   help="relation heads: 2D box geometry only, no 3D descriptors from the depth image")
    p.add_argument("--balance", type=float, default=0.0,
                   help="classifier: class weights ∝ (1 / frequency) ** BALANCE (0: none)")
    p.add_argument("--crop-px", type=int, default=None, metavar="PX",
                   help="classifier: crop side in pixels (default 64, or the --init's)")
    p.add_argument("--jitter", type=float, default=0.0,
                   help="classifier: random zoom and shift of the crops, as a share of the crop")
    p.add_argument("--merge", default=None, metavar="CKPT|none",
                   help="classifier: the learned merge step whose segments are the examples "
                        "(default: the rule merge); join-gate: the merge whose segments step 5 "
                        "joins (default: the bundled one)")
    p.add_argument("--join-gate", default=None, metavar="CKPT|bundled|none",
                   help="classifier, relations --arch trees: the gate of the segments' step 5 "
                        "for the examples / rows of the depth segments (default: none, every "
                        "candidate joined)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--limit-minutes", type=float, default=None,
                   help="stop after the epoch that passes this wall time")
    shape_cli.add_train_options(p)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("eval", help="evaluate relation, grasp or 3D shape models with the "
                                    "reference metrics")
    p.add_argument("what", choices=("relations", "grasps", "shape", "areas"))
    p.add_argument("--data", type=Path, required=True, nargs="+",
                   help="folder(s) of labelled scenes (relations and grasps: one)")
    _model_options(p)
    shape_cli.add_eval_options(p)
    p.add_argument("--json", type=Path, default=None, help="write the metrics here")
    p.add_argument("--per-scene", type=Path, default=None, metavar="OUT.jsonl",
                   help="write one JSON line per scene (key, n_objects, errors, correct)")
    p.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    p.add_argument("--sim", action="store_true",
                   help="grasps: simulated top-1 success per object (synthetic scenes; the "
                        "network's top grasp lifted to 3D and tried with a floating Panda hand)")
    p.add_argument("--jaw", choices=("hand", "reference"), default="hand",
                   help="grasps: a predicted rectangle's jaw size is the Panda's pad width at its "
                        "depth, as the simulated labels draw it (default), or the reference "
                        "post-processing's opening / 2")
    p.add_argument("--views", type=_grasp_views, default=None, metavar="N",
                   help="grasps: average the network's maps over N turned and mirrored copies of "
                        "its input, 1 to 8 (default: the network's own, GR-ConvNet 4, GG-CNN 2; "
                        "1 = the input alone, the reference)")
    p.add_argument("--angle-blur", choices=("vectors", "reference"), default="vectors",
                   help="grasps: blur cos 2θ and sin 2θ before taking the angle (default), or "
                        "the angle itself as the reference post-processing does")
    p.add_argument("--select", choices=("fitted", "network"), default="fitted",
                   help="grasps: the top-1 is the best grasp the open hand fits around in the "
                        "depth points, as the app executes them (default; the network's top-1 "
                        "where none fits), or the network's highest-quality rectangle")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("calibrate", help="choose a 3D net's occupancy or contact threshold on "
                                         "validation scenes and store it in its checkpoint")
    p.add_argument("what", choices=("shape", "areas"))
    p.add_argument("model", type=Path, help="the checkpoint to calibrate (rewritten in place)")
    p.add_argument("--val", type=Path, required=True, nargs="+",
                   help="folder(s) of validation scenes (generated; areas: with grasp labels)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 1)")
    p.set_defaults(func=_cmd_calibrate)

    p = sub.add_parser("ensemble", help="one object model from several crop classifiers: their "
                                        "class probabilities averaged")
    p.add_argument("classifiers", type=Path, nargs="+", help="classifier checkpoints (one "
                   "vocabulary, one way of cutting segments)")
    p.add_argument("--out", type=Path, required=True, help="the ensemble checkpoint to write")
    p.add_argument("--no-flip", action="store_true", help="no mirror-image pass: two members "
                   "then cost what one member with its mirror costs")
    p.set_defaults(func=_cmd_ensemble)

    p = sub.add_parser("predict", help="predict objects, relations and the grasp order of a scene")
    p.add_argument("scene_dir", type=Path)
    _model_options(p)
    p.add_argument("--grasps", default="ensemble",
                   help="grasp network: the bundled ensemble (default: GR-ConvNet and GG-CNN "
                        "averaged), grconvnet or ggcnn, a checkpoint, or none")
    p.add_argument("--json", type=Path, default=None, help="write the prediction here")
    shape_cli.add_predict_options(p)
    p.set_defaults(func=_cmd_predict)

    p = sub.add_parser("bench-sequence",
                       help="the Panda clears every scene in an order; safe-sequence metrics")
    p.add_argument("--data", type=Path, required=True, help="folder of scenes")
    p.add_argument("--order", choices=("labels", "predicted", "random", "reverse"),
                   default="labels", help="labels: the labelled relation graph; predicted: the "
                   "bundled models (models.Pipeline())")
    p.add_argument("--grasps", choices=("analytic", "labels", "predicted"), default="analytic",
                   help="analytic top grasps on the object points, or the labelled rectangles")
    p.add_argument("--replan", action="store_true",
                   help="with --order predicted: look again before each pick (the simulated "
                        "camera renders what is left, the models predict on it) — a closed "
                        "loop, as a real robot runs it; without it the order comes from the "
                        "first view alone")
    p.add_argument("--workers", type=int, default=1, help="parallel processes")
    p.add_argument("--seed", type=int, default=0, help="seed of the random order")
    p.add_argument("--limit", type=int, default=None, help="only the first N scenes")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.set_defaults(func=_cmd_bench_sequence)

    p = sub.add_parser("validate", help="check scenes; one line per problem, non-zero exit if any")
    p.add_argument("dir", type=Path, help="a scene folder or a folder of scenes")
    p.set_defaults(func=_cmd_validate)
    _add_format_commands(sub)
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
