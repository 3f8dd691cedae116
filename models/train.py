"""Training commands: the detector, then relation heads on its (frozen) feature maps.

Deterministic given the seed (single process, fixed thread count), resumable (a training-state
file next to the output is written every epoch and picked up again), tqdm progress, and
``torchrun``-compatible: with WORLD_SIZE > 1 the epoch is sharded, gradients are averaged, the
BatchNorm recalibration is shared, and only rank 0 writes (checkpoints, train state, progress
bars, messages). Model and data go to the GPU when CUDA is available (models.distributed).
"""
from __future__ import annotations

import random
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from annotator import Store

from . import distributed
from .checkpoint import Checkpoint, CheckpointError, save_checkpoint, state_digest
from .data import SceneSample, load_sample, scan_categories
from .depth_geometry import depth_geometry_table
from .detector import DetectorConfig, build_detector
from .classifier_ensemble import CROP_CLASSIFIERS
from .loading import load_detector, load_named_merge_net, load_object_model
from .metrics import match_detections
from .op2l import ObjectPairPooling, PooledPairs
from .pipeline import classify_segments
from .relations import RelationConfig, RelationNet


def seed_everything(seed: int) -> torch.Generator:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    return torch.Generator().manual_seed(seed)


def _state_path(out: Path) -> Path:
    return out.with_name(out.name + ".train-state")


def _load_state(out: Path):
    path = _state_path(out)
    if not path.exists():
        return None
    return torch.load(path, map_location="cpu", weights_only=True)


def _save_state(out: Path, state: dict) -> None:
    if torch.cuda.is_available():
        state = {**state, "cuda_rng": torch.cuda.get_rng_state()}
    tmp = _state_path(out).with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(_state_path(out))


def _resume(out: Path, model, opt, sched, gen: torch.Generator) -> tuple[int, list[float]]:
    """Restore an interrupted run's state (if any): the epoch to start from and the history.
    Says so on stderr: the state file holds no record of the data it was trained on, so a run
    whose data changed since (e.g. relabelled in place) would otherwise continue unnoticed."""
    state = _load_state(out)
    if state is None:
        return 0, []
    print(f"resuming from {_state_path(out)} after epoch {state['epoch']} (delete it to start "
          f"over)", file=sys.stderr)
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    gen.set_state(state["generator"])
    torch.set_rng_state(state["torch_rng"])  # GSAGED's neighbour sampling draws from it
    if "cuda_rng" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda_rng"])
    return state["epoch"], list(state["history"])


@dataclass
class TrainReport:
    out: Path
    epochs: int
    seconds: float
    final_loss: float
    history: list[float] = field(default_factory=list)
    wrote: bool = True  # False on the ranks > 0 of a torchrun job: they write nothing
    state_digest: str = ""  # of the final weights as saved (models.checkpoint.state_digest)


def as_folders(data: Path | list[Path]) -> list[Path]:
    """A training command's data: one folder or several."""
    return list(data) if isinstance(data, (list, tuple)) else [data]


def _load_samples(data: Path | list[Path], categories: list[str], input_kind: str, desc: str
                  ) -> list[SceneSample]:
    """Every scene of one folder, or of several in the order given."""
    stores = [Store(d) for d in as_folders(data)]
    keys = [(store, k) for store in stores for k in store.keys()]
    return [load_sample(store, k, categories, input_kind)
            for store, k in tqdm(keys, desc=f"load {desc}", unit="scene", file=sys.stderr,
                                 disable=not distributed.is_main())]


def train_detector(data: Path, out: Path, input_kind: str = "rgb", epochs: int = 10,
                   seed: int = 0, batch_size: int = 4, lr: float = 1e-3,
                   command: str = "", limit_minutes: float | None = None,
                   max_steps: int | None = None) -> TrainReport:
    """Faster R-CNN from scratch with AdamW + warm-up + cosine decay, horizontal flips."""
    rank, size = distributed.world()
    gen = seed_everything(seed)
    categories = scan_categories(Store(data))
    config = DetectorConfig(categories=categories, input=input_kind)
    dev = distributed.device()
    model = build_detector(config).to(dev)
    samples = _load_samples(data, categories, input_kind, "train")
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, len(samples) // (batch_size * size))
    total = steps_per_epoch * epochs
    warmup = min(300, total // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(
        # a Python float: numpy scalars in the scheduler state would not load with weights_only
        opt, lambda s: float(min(1.0, (s + 1) / max(1, warmup)) * 0.5 * (1 + np.cos(np.pi * min(s, total) / total))))
    start_epoch, history = _resume(out, model, opt, sched, gen)
    ddp = distributed.wrap(model)
    t0 = time.perf_counter()
    for epoch in range(start_epoch, epochs):
        ddp.train()
        order = distributed.shard(torch.randperm(len(samples), generator=gen).tolist(), rank, size)
        bar = tqdm(range(steps_per_epoch), desc=f"detector epoch {epoch + 1}/{epochs}",
                   file=sys.stderr, disable=rank != 0)
        running = []
        for step in bar:
            batch = [samples[i] for i in order[step * batch_size:(step + 1) * batch_size]]
            flips = torch.rand(len(batch), generator=gen) < 0.5
            images, targets = [], []
            for s, flip in zip(batch, flips):
                img, boxes = s.image, s.boxes.clone()
                if flip:
                    w = img.shape[-1]
                    img = img.flip(-1)
                    boxes[:, [0, 2]] = w - boxes[:, [2, 0]]
                images.append(img.to(dev))
                targets.append({"boxes": boxes.to(dev), "labels": s.labels.to(dev)})
            losses = ddp(images, targets)
            loss = sum(losses.values())
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 10.0)
            opt.step()
            sched.step()
            running.append(float(loss))
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.3f}")
            if max_steps and step + 1 >= max_steps:
                break
        history.append(distributed.mean_over_ranks(sum(running), len(running)))
        recalibrate_batchnorm(model, samples)  # every rank: the statistics are shared
        if rank == 0:
            _save_state(out, {"model": distributed.unwrap(ddp).state_dict(),
                              "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                              "generator": gen.get_state(), "torch_rng": torch.get_rng_state(), "epoch": epoch + 1, "history": history})
            _save_final(out, "detector", config.to_dict(), model, data, command, seed, history,
                        time.perf_counter() - t0, epoch + 1)
        if _time_is_up(t0, limit_minutes):
            if rank == 0:
                print(f"stopping after epoch {epoch + 1}: time limit of {limit_minutes} min "
                      "reached", file=sys.stderr)
            break
    distributed.barrier()
    _finish(out, rank, len(history), epochs)
    return TrainReport(out, len(history), time.perf_counter() - t0, history[-1] if history else 0.0,
                       history, rank == 0, state_digest(model.state_dict()))


def _time_is_up(t0: float, limit_minutes: float | None) -> bool:
    """Rank 0's clock decides, so all processes stop after the same epoch."""
    up = limit_minutes is not None and (time.perf_counter() - t0) / 60 >= limit_minutes
    return distributed.rank0_decides(up)


@torch.no_grad()
def recalibrate_batchnorm(model, samples: list[SceneSample], n_images: int = 240,
                          batch_size: int = 4) -> None:
    """Recompute the backbone's BatchNorm statistics as a plain average over ``n_images``
    training images with the final weights. MobileNetV3's BN momentum (0.01) makes the running
    statistics lag far behind weights trained from scratch, and a detector evaluated with them
    finds nothing; this is "precise BN" (Wu & He). All BN layers live in the backbone.

    Under torchrun each rank runs its share of the batches and the averages are combined over
    the ranks (weighted by batch count), so every rank ends with the same statistics."""
    bns = [m for m in model.backbone.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not bns:
        return
    saved = [(m.momentum, m.training) for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
        m.train()
    step = max(1, len(samples) // n_images)
    chosen = samples[::step][:n_images]
    batches = [chosen[k:k + batch_size] for k in range(0, len(chosen), batch_size)]
    rank, size = distributed.world()
    dev = next(model.parameters()).device
    mine = batches[rank::size]
    for batch in mine:
        images, _ = model.transform([s.image.to(dev) for s in batch])
        model.backbone(images.tensors)
    stats = [t for m in bns for t in (m.running_mean, m.running_var)]
    n_batches = distributed.average_weighted(stats, len(mine))
    for m, (momentum, training) in zip(bns, saved):
        m.num_batches_tracked.fill_(int(round(n_batches)))
        m.momentum = momentum
        m.train(training)


def _finish(out: Path, rank: int, done: int, epochs: int) -> None:
    """A finished run needs no resume state; an interrupted one keeps it."""
    if rank == 0 and done >= epochs:
        _state_path(out).unlink(missing_ok=True)


def _save_final(out: Path, kind: str, config: dict, model: torch.nn.Module, data: Path | list[Path],
                command: str, seed: int, history: list[float], seconds: float, epochs: int,
                extra: dict | None = None) -> None:
    import platform

    meta = {"data": ", ".join(str(d) for d in as_folders(data)), "command": command, "seed": seed, "epochs": epochs,
            "loss_history": [round(h, 5) for h in history], "train_seconds": round(seconds, 1),
            "machine": f"{platform.machine()} {platform.processor() or ''} "
                       f"{torch.get_num_threads()} threads, torch {torch.__version__}".strip(),
            "processes": _world_size(), "device": distributed.device().type,
            **(extra or {})}
    save_checkpoint(out, Checkpoint(kind, config, distributed.unwrap(model).state_dict(), meta))


def _world_size() -> int:
    return distributed.world()[1]


# -- relations -----------------------------------------------------------------------------
@dataclass
class PairExample:
    """Cached OP2L output of one image's boxes (GT = offline, or matched detections = online)."""

    pooled: PooledPairs
    boxes: torch.Tensor
    image_size: tuple[int, int]
    targets: torch.Tensor  # (P,) class index 0..2 (label − 1)
    online: bool


def _segment_detections(classifier, s: SceneSample, merge_net=None
                        ) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """The depth segments the crop classifier keeps (merged by ``merge_net``, as the pipeline
    merges them), matched to GT at IoU > 0.5 whatever their class (the relation head never
    sees the class): (boxes, GT index, masks image) of the matched ones; masks values are
    1..len(boxes)."""
    depth = s.depth_m if s.depth_m is not None else s.scene.depth_m()
    objects = classify_segments(classifier, s.rgb, depth, s.scene, merge_net=merge_net)
    match = match_detections(objects.boxes, np.zeros(len(objects.boxes)), s.boxes.numpy(),
                             np.zeros(len(s.boxes)))
    ok = np.flatnonzero(match >= 0)
    new_id = np.zeros(len(objects.boxes) + 1, objects.instance_image.dtype)  # 0 stays 0
    new_id[ok + 1] = np.arange(1, len(ok) + 1)
    masks = new_id[objects.instance_image]
    return torch.as_tensor(objects.boxes[ok], dtype=torch.float32), match[ok], masks


@torch.no_grad()
def cache_pair_examples(samples: list[SceneSample], detector, config: DetectorConfig,
                        relation_config: RelationConfig, online: bool = True,
                        segments_classifier=None, segments_merge=None) -> list[PairExample]:
    """Pool every image's pairs once from the frozen detector's feature maps (offline: GT boxes;
    online: detections above 0.5 matched to GT, labelled by their GT match, as in VMRN). With
    ``segments_classifier`` (a models.crop_classifier.CropClassifier) the online examples are
    its depth segments instead of the detector's boxes, with their masks as the point source."""
    pool = ObjectPairPooling(relation_config.feature_names, relation_config.pooled_size)
    dev = next(detector.parameters()).device
    out: list[PairExample] = []
    for s in tqdm(samples, desc="pool pair features", unit="scene", file=sys.stderr,
                  disable=not distributed.is_main()):
        images, _ = detector.transform([s.image.to(dev)])
        feats = detector.backbone(images.tensors)
        size = tuple(images.image_sizes[0])
        scale = size[0] / s.image.shape[1]
        box_sets = [(s.boxes, np.arange(len(s.boxes)), False, None)]
        if online and segments_classifier is not None:
            boxes, gt_index, masks = _segment_detections(segments_classifier, s, segments_merge)
            if len(boxes) >= 2:
                box_sets.append((boxes, gt_index, True, masks))
        elif online:
            proposals, _ = detector.rpn(images, feats)
            det, _ = detector.roi_heads(feats, proposals, images.image_sizes)
            det = detector.transform.postprocess(det, images.image_sizes, [tuple(s.image.shape[1:])])[0]
            keep = det["scores"] > 0.5
            boxes, labels = det["boxes"][keep].cpu(), det["labels"][keep].cpu()
            match = match_detections(boxes.numpy(), labels.numpy(), s.boxes.numpy(), s.labels.numpy())
            ok = match >= 0
            if ok.sum() >= 2:
                box_sets.append((boxes[torch.from_numpy(ok)], match[ok], True, None))
        # read once per scene: the GT boxes need it twice, and RGB-D samples already hold it
        depth = None
        if relation_config.depth_geometry:
            depth = s.depth_m if s.depth_m is not None else s.scene.depth_m()
        for boxes, gt_index, is_online, masks in box_sets:
            if len(boxes) < 2:
                continue
            b = boxes * scale
            pooled = _pooled_to(pool(feats, [b.to(dev)], [size])[0], torch.device("cpu"))
            pl = s.pair_labels[np.ix_(gt_index, gt_index)]
            targets = torch.as_tensor(pl[pooled.pairs[:, 0].numpy(), pooled.pairs[:, 1].numpy()] - 1)
            if not relation_config.depth_geometry:
                out.append(PairExample(pooled, b, size, targets.long(), is_online))
                continue
            # Box detections have no masks: their points are the box pixels; segments bring
            # theirs. GT boxes are used twice, with the instance masks (as at evaluation with GT
            # boxes) and with box pixels, so the head learns from both kinds of evidence.
            if masks is not None:
                point_sources = [(list(range(1, len(boxes) + 1)), masks)]
            elif is_online:
                point_sources = [(None, None)]
            else:
                point_sources = [(s.instances, None), (None, None)]
            for instances, image in point_sources:
                table = depth_geometry_table(s.scene, boxes.numpy(), instances, depth_m=depth,
                                             instance_image=image)
                out.append(PairExample(pooled.with_pair_table(torch.from_numpy(table)), b, size,
                                       targets.long(), is_online))
    return out


def train_relations(data: Path | list[Path], detector_path: Path, outs: dict[str, Path],
                    epochs: int = 12, seed: int = 0, lr: float = 1e-3, online_weight: float = 0.5,
                    command: str = "", limit_minutes: float | None = None,
                    depth_geometry: bool = True, objects_path: Path | None = None,
                    near_dm: float | None = None) -> list[TrainReport]:
    """Train one relation head per ``outs`` entry (arch → checkpoint path) on OP2L features
    pooled once from the frozen detector (the feature extractor they share), with the depth
    image's pair descriptors unless ``depth_geometry`` is False. ``data``: one folder or
    several (e.g. 2–5 and 6–12 object scenes). ``objects_path``: a crop-classifier checkpoint
    whose depth segments (with their masks) are the online examples; None: the detector's
    boxes. ``near_dm``: RelationConfig.near_dm of the heads (None: every pair scored)."""
    detector, det_config = load_detector(detector_path)
    detector.to(distributed.device())
    classifier = merge_net = None
    if objects_path is not None:
        classifier, _ = load_object_model(objects_path)
        if not isinstance(classifier, CROP_CLASSIFIERS):
            raise CheckpointError(f"{objects_path}: kind: the online examples need a crop "
                                  f"classifier checkpoint ('classifier' or "
                                  f"'classifier-ensemble'), or --objects detector")
        merge_net = load_named_merge_net("bundled")  # the segments as the pipeline cuts them
    samples = _load_samples(data, det_config.categories, det_config.input, "train")
    pooling = RelationConfig(in_channels=det_config.fpn_channels, depth_geometry=depth_geometry)
    examples = cache_pair_examples(samples, detector, det_config, pooling,
                                   segments_classifier=classifier, segments_merge=merge_net)
    del samples
    meta = {"detector_checkpoint": str(detector_path), "n_examples": len(examples),
            "n_online_examples": sum(e.online for e in examples),
            "online_examples": str(objects_path) if objects_path else "detector boxes",
            "data_folders": [str(d) for d in as_folders(data)]}
    if classifier is not None:  # how its segments were merged
        meta["online_examples_merge"] = "learned (bundled)" if merge_net is not None else "rule"
    return [fit_relation_head(examples, RelationConfig(arch=arch, in_channels=det_config.fpn_channels,
                                                       depth_geometry=depth_geometry,
                                                       near_dm=near_dm if depth_geometry else None),
                              out, data, epochs, seed, lr, online_weight, command, limit_minutes, meta)
            for arch, out in outs.items()]


def fit_relation_head(examples: list[PairExample], config: RelationConfig, out: Path, data: Path,
                      epochs: int, seed: int, lr: float, online_weight: float, command: str,
                      limit_minutes: float | None, meta: dict) -> TrainReport:
    """AdamW + cosine decay on cached examples, 8 images per step;
    loss = (1 − λ)·L_offline + λ·L_online with λ = 0.5 as in VMRN."""
    rank, size = distributed.world()
    gen = seed_everything(seed)
    dev = distributed.device()
    net = RelationNet(config).to(dev)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    start_epoch, history = _resume(out, net, opt, sched, gen)
    t0 = time.perf_counter()
    batch = 8
    for epoch in range(start_epoch, epochs):
        net.train()
        order = distributed.shard(torch.randperm(len(examples), generator=gen).tolist(), rank, size)
        running = []
        bar = tqdm(range(0, len(order), batch), desc=f"{config.arch} epoch {epoch + 1}/{epochs}",
                   file=sys.stderr, disable=rank != 0)
        for start in bar:
            loss = 0.0
            for i in order[start:start + batch]:
                ex = examples[i]
                # with near_dm the far pairs are left out, as at inference
                pooled, keep = net.select_pooled(_pooled_to(ex.pooled, dev), len(ex.boxes))
                targets = ex.targets.to(dev)[keep]
                res = net.forward_pooled(pooled, ex.boxes.to(dev), ex.image_size)
                if not res.scored.any():
                    continue
                ce = F.cross_entropy(res.logits[res.scored], targets[res.scored])
                loss = loss + ce * (online_weight if ex.online else 1 - online_weight)
            # all ranks step together: a rank without a loss this step adds zero gradients
            if not distributed.any_rank(torch.is_tensor(loss)):
                continue
            opt.zero_grad()
            if torch.is_tensor(loss):
                loss.backward()
                running.append(float(loss.detach()))
            distributed.average_gradients(net.parameters())
            opt.step()
            if running:
                bar.set_postfix(loss=f"{np.mean(running[-20:]):.4f}")
        sched.step()
        history.append(distributed.mean_over_ranks(sum(running), len(running)))
        if rank == 0:
            _save_state(out, {"model": net.state_dict(), "optimizer": opt.state_dict(),
                              "scheduler": sched.state_dict(), "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                              "epoch": epoch + 1, "history": history})
            _save_final(out, "relations", config.to_dict(), net, data, command, seed, history,
                        time.perf_counter() - t0, epoch + 1, meta)
        if _time_is_up(t0, limit_minutes):
            break
    distributed.barrier()
    _finish(out, rank, len(history), epochs)
    return TrainReport(out, len(history), time.perf_counter() - t0, history[-1] if history else 0.0,
                       history, rank == 0, state_digest(net.state_dict()))


def _pooled_to(pooled: PooledPairs, dev: torch.device) -> PooledPairs:
    if pooled.objects.device == dev:
        return pooled
    return PooledPairs(*(getattr(pooled, f.name).to(dev) for f in fields(PooledPairs)))
