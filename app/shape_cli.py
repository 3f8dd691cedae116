"""``stacklens train|eval shape|areas``: the 3D nets on voxel examples of generated scenes."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

KINDS = {"shape": "completion", "areas": "areas"}


def _examples(dirs: list[Path], limit: int | None):
    from models.shape_train import ShapeExamples

    from .shape_examples import load_examples

    return ShapeExamples.concatenate([load_examples(d, limit) for d in dirs])


def train(args: argparse.Namespace, command: str) -> int:
    import torch

    from models.shape_train import train_shape_net

    torch.set_num_threads(args.threads or 1)
    data = args.data if isinstance(args.data, list) else [args.data]
    examples = _examples(data, args.limit)
    report = train_shape_net(examples, KINDS[args.what], args.out, epochs=args.epochs,
                             seed=args.seed, widths=tuple(args.widths),
                             data=",".join(str(d) for d in data), command=command,
                             limit_minutes=args.limit_minutes, batch_size=args.batch_size,
                             max_steps=args.max_steps, init=args.init,
                             pos_weight=args.pos_weight, seen_free=args.seen_free,
                             widen=args.widen)
    print(f"saved {report.out} after {report.epochs} epoch(s) in {report.seconds / 60:.1f} min, "
          f"final loss {report.final_loss:.4f}")
    if args.val:
        _calibrate(args.out, KINDS[args.what], args.val)
    return 0


def calibrate(args: argparse.Namespace) -> int:
    """``stacklens calibrate shape|areas CKPT --val DIR...``: choose and store the threshold."""
    import torch

    torch.set_num_threads(args.threads or 1)
    _calibrate(args.model, KINDS[args.what], args.val)
    return 0


def _calibrate(path: Path, kind: str, val: list[Path]) -> None:
    from models.shape_train import calibrate_checkpoint

    val = val if isinstance(val, list) else [val]
    row = calibrate_checkpoint(path, kind, _examples(val, None), ",".join(str(d) for d in val))
    what = "occupancy" if kind == "completion" else "contact"
    scores = ", ".join(f"{k} {v}" for k, v in row.items() if k != "threshold")
    print(f"{what} threshold {row['threshold']} chosen on {', '.join(map(str, val))} "
          f"and stored in {path}: {scores}")


def evaluate(args: argparse.Namespace) -> int:
    import torch

    from models.loading import bundled
    from models.shape_stage import load_shape_net
    from models.shape_train import evaluate_areas, evaluate_completion

    torch.set_num_threads(args.threads or 1)
    kind = KINDS[args.what]
    data = args.data if isinstance(args.data, list) else [args.data]
    examples = _examples(data, args.limit)
    net, _, _ = load_shape_net(args.model or bundled(kind), kind)
    if kind == "completion":
        metrics = evaluate_completion(net, examples, mirror=not args.no_mirror,
                                      threshold=args.threshold)
        print(f"completion IoU {metrics['iou']} over {metrics['n']} object views "
              f"(by split: {metrics['iou_by_split']}; observed voxels alone "
              f"{metrics['iou_observed_only']}; threshold {metrics['threshold']}, mirror "
              f"{'on' if metrics['mirror'] else 'off'}), {metrics['ms_per_object']} ms/object")
        worst_first = sorted(metrics["iou_by_category"].items(), key=lambda kv: kv[1])
        print("by category, lowest first: " + ", ".join(f"{c} {v:.3f}" for c, v in worst_first))
    else:
        chain = None
        if args.completed:
            chain = load_shape_net(args.completion or bundled("completion"), "completion")[0]
        metrics = evaluate_areas(net, examples, chain, args.threshold)
        print(f"grasp areas on {metrics['n']} objects ({metrics.get('input')} input, threshold "
              f"{metrics.get('threshold')}): IoU "
              f"{metrics['iou']}, precision {metrics['precision']}, recall {metrics['recall']}, "
              f"{metrics['ms_per_object']} ms/object")
    metrics["data"] = [str(d) for d in data]
    metrics["model"] = str(args.model or bundled(kind))
    if args.json:
        from annotator.atomic import write_json_atomic

        write_json_atomic(args.json, metrics)
        print(f"wrote {args.json}")
    else:
        print(json.dumps(metrics, indent=2))
    return 0


def add_train_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--widths", type=int, nargs=2, default=(8, 16), metavar=("C1", "C2"),
                   help="shape/areas: channels of the 3D U-Net at its two resolutions")
    p.add_argument("--limit", type=int, default=None, help="shape/areas: only the first N scenes")
    p.add_argument("--batch-size", type=int, default=16, help="shape/areas: grids per step")
    p.add_argument("--init", type=Path, default=None,
                   help="shape/areas/grasps/classifier: start from this checkpoint's weights "
                        "(and its widths; grasps: its architecture settings; classifier: its "
                        "categories and segment settings)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="shape/areas: stop after this many optimiser steps in all")
    p.add_argument("--seen-free", action="store_true",
                   help="shape: the completion also reads the voxels the camera saw through "
                        "(a second input channel; a one-channel --init is widened, answering "
                        "as before until trained)")
    p.add_argument("--widen", type=int, nargs=2, default=None, metavar=("C1", "C2"),
                   help="shape/areas, with --init: widen its net to these channels, answering "
                        "exactly as before until trained (models.shape_nets.widen_shape_net)")
    p.add_argument("--pos-weight", type=float, default=None,
                   help="shape/areas: BCE weight of positives (default 2 shape, 3 areas)")
    p.add_argument("--val", type=Path, nargs="+", default=None,
                   help="shape/areas: validation folder(s) on which the occupancy or contact "
                        "threshold is chosen after training (stored in the checkpoint; default "
                        "0.5)")


def add_eval_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, default=None,
                   help="grasps, shape or areas checkpoint (default: the bundled one; grasps "
                        "also take the bundled names ensemble (default) / grconvnet / ggcnn, "
                        "and an ensemble of any networks joined by +, e.g. my.pt+ggcnn)")
    p.add_argument("--completed", action="store_true",
                   help="areas: feed the completed partial view instead of the true shape")
    p.add_argument("--completion", type=Path, default=None,
                   help="areas --completed: completion checkpoint (default: bundled)")
    p.add_argument("--threshold", type=float, default=None,
                   help="shape/areas: occupancy or contact threshold (default: the checkpoint's; "
                        "for areas 0 marks every surface voxel, the trivial baseline)")
    p.add_argument("--no-mirror", action="store_true",
                   help="shape: the completion's answer alone, not averaged with its answer to "
                        "the mirrored grid")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 1)")


def add_predict_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-shape", dest="shape", action="store_false",
                   help="skip the 3D stage (partial voxels, completion, grasp areas, PCA)")
    p.add_argument("--shape-model", type=Path, default=None,
                   help="completion checkpoint (default: the bundled one)")
    p.add_argument("--areas-model", type=Path, default=None,
                   help="grasp-area checkpoint (default: the bundled one, when there is one)")


def shape_checkpoints(args: argparse.Namespace) -> tuple[Path, Path | None]:
    """The completion and grasp-area checkpoints predict uses (areas: None when none exists)."""
    from models.loading import bundled

    shape = args.shape_model or bundled("completion")
    areas = args.areas_model or bundled("areas")
    return shape, areas if Path(areas).exists() or args.areas_model else None


def print_shapes(pred, names: dict[int, str]) -> None:
    for s in pred.shapes:
        if s.error:
            print(f"  3D {names[s.object_id]}: {s.error}")
            continue
        angle = "axis ill-defined" if s.axes is None or s.axes.ill_defined \
            else f"wrist {s.axes.wrist_angle_deg:.0f}°"
        print(f"  3D {names[s.object_id]}: {int(s.partial.sum())} → {int(s.completed.sum())} "
              f"voxels, grasp at {', '.join(f'{v:.3f}' for v in s.grasp_point)} m, {angle}"
              + "".join(f"; {w}" for w in s.warnings if 'ill-defined' not in w)
              + f" ({s.timings_ms.get('total', 0):.0f} ms)")
