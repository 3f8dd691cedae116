"""Training the crop classifier (``stacklens train classifier``) on the segments of generated
scenes.

Examples are what the classifier will see at run time: every segment ``segment_objects`` cuts
from a training image, labelled with the category of the object it overlaps at IoU ≥ 0.5, or
NONE (a piece, a merge, the table); plus one example per labelled object cut with its true
mask. They are cached next to the data (``DIR/.crop-examples-<hash>.npz``), so a second run or
an evaluation starts at once. Deterministic for a seed, resumable, tqdm progress.
"""
from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from annotator import Store

from . import distributed
from .checkpoint import load_checkpoint, load_state_strict, state_digest
from .crop_classifier import (ClassifierConfig, CropExample, as_tensors, build_crop_classifier,
                              scene_examples)
from .data import scan_categories
from .depth_segments import segment_objects
from .loading import load_join_gate_for, load_named_merge_net
from .train import (TrainReport, _finish, _resume, _save_final, _save_state, _time_is_up,
                    as_folders, seed_everything)

MATCH_IOU = 0.5


@dataclass
class ExampleSet:
    images: np.ndarray  # (n, C, s, s) uint8
    features: np.ndarray  # (n, F) float32
    labels: np.ndarray  # (n,) int64 class index (0 = NONE)
    from_segments: np.ndarray  # (n,) bool: cut by the segmenter (False: a true mask)

    def __len__(self) -> int:
        return len(self.labels)


def segment_labels(segments: np.ndarray, instances: np.ndarray | None,
                   class_of_instance: dict[int, int]) -> np.ndarray:
    """Class of each segment 1..n: the class of the instance it overlaps at IoU ≥ 0.5 (a
    segment can match at most one), else 0."""
    n = int(segments.max())
    out = np.zeros(n, np.int64)
    if instances is None or n == 0:
        return out
    inst = instances.astype(np.int64)
    both = np.bincount(segments.ravel() * (inst.max() + 1) + inst.ravel(),
                       minlength=(n + 1) * (inst.max() + 1)).reshape(n + 1, inst.max() + 1)
    seg_area, inst_area = both.sum(1), both.sum(0)
    for s in range(1, n + 1):
        for i, cls in class_of_instance.items():
            if i <= inst.max() and both[s, i]:
                iou = both[s, i] / (seg_area[s] + inst_area[i] - both[s, i])
                if iou >= MATCH_IOU:
                    out[s - 1] = cls
    return out


def _cache_path(data: Path, config: ClassifierConfig, merge_digest: str = "",
                gate_digest: str = "") -> Path:
    parts = [config.crop_px, config.margin, config.categories, config.segments.to_dict()]
    parts += [merge_digest] if merge_digest else []  # the rule merge keeps its old caches
    parts += [{"join_gate": gate_digest}] if gate_digest else []  # so does the ungated join
    key = json.dumps(parts, sort_keys=True).encode()
    return Path(data) / f".crop-examples-{hashlib.sha1(key).hexdigest()[:10]}.npz"


def build_examples(data: Path, config: ClassifierConfig, true_masks: bool = True,
                   merge_net=None, join_gate=None) -> ExampleSet:
    """Examples of every scene in ``data`` (cached), from the segments that ``merge_net``
    (``models.segment_merge``; None: the rule) merges and step 5 joins with ``join_gate``
    (``models.join_gate.JoinGate``; None: every candidate)."""
    cache = _cache_path(data, config, merge_net_digest(merge_net),
                        join_gate.digest() if join_gate is not None else "")
    if cache.exists():
        z = np.load(cache)
        return ExampleSet(z["images"], z["features"], z["labels"], z["from_segments"])
    store = Store(data)
    index = {c: k + 1 for k, c in enumerate(config.categories)}
    examples: list[CropExample] = []
    labels: list[int] = []
    from_segments: list[bool] = []
    for key in tqdm(store.keys(), desc="crop examples", unit="scene", file=sys.stderr):
        scene, lab = store.load(key)
        rgb, depth, instances = scene.rgb(), scene.depth_m(), scene.instances()
        classes = {o.instance: index.get(o.category, 0) for o in lab.objects
                   if o.instance is not None}
        segments = segment_objects(rgb, depth, scene.camera, config.segments, merge_net,
                                   join_gate)
        examples += scene_examples(segments, rgb, depth, scene.camera, config)
        labels += segment_labels(segments, instances, classes).tolist()
        from_segments += [True] * int(segments.max())
        if true_masks and instances is not None:
            ids = [i for i in classes if (instances == i).any()]
            truth = np.zeros(instances.shape, np.int32)
            for k, i in enumerate(ids, 1):
                truth[instances == i] = k
            examples += scene_examples(truth, rgb, depth, scene.camera, config)
            labels += [classes[i] for i in ids]
            from_segments += [False] * len(ids)
    out = ExampleSet(np.stack([e.image for e in examples]), np.stack([e.features for e in examples]),
                     np.array(labels, np.int64), np.array(from_segments, bool))
    tmp = cache.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, images=out.images, features=out.features, labels=out.labels,
                        from_segments=out.from_segments)
    tmp.replace(cache)
    return out


def merge_net_digest(merge_net) -> str:
    """The learned merge's weights digest ("" for the rule merge)."""
    return "" if merge_net is None else state_digest(merge_net.state_dict())


def concatenate(sets: list[ExampleSet]) -> ExampleSet:
    if len(sets) == 1:
        return sets[0]
    return ExampleSet(*(np.concatenate([getattr(e, f) for e in sets])
                        for f in ("images", "features", "labels", "from_segments")))


def _augment(images: torch.Tensor, gen: torch.Generator, jitter: float = 0.1) -> torch.Tensor:
    """Horizontal flips, a brightness change of the colour channels (the renderer's light
    varies from scene to scene) and a random zoom and shift of up to ``jitter`` of the crop
    (a segment's box is never exactly the object's)."""
    n = len(images)
    flip = torch.rand(n, generator=gen) < 0.5
    images = images.clone()
    images[flip] = images[flip].flip(-1)
    gain = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=gen)
    images[:, :3] = (images[:, :3] * gain).clamp(0, 1)
    if jitter > 0:
        scale = 1 + jitter * (2 * torch.rand(n, generator=gen) - 1)
        shift = jitter * (2 * torch.rand(n, 2, generator=gen) - 1)
        theta = torch.zeros(n, 2, 3)
        theta[:, 0, 0] = theta[:, 1, 1] = scale
        theta[:, :, 2] = shift
        grid = F.affine_grid(theta, list(images.shape), align_corners=False)
        images = F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros",
                               align_corners=False)
    return images


def class_weights(labels: np.ndarray, n_classes: int, power: float) -> torch.Tensor:
    """Loss weight per class ∝ (1 / frequency) ** ``power`` (0: all 1), mean 1 over examples:
    boxes are a quarter of the objects and would otherwise absorb every doubtful segment."""
    counts = np.bincount(labels, minlength=n_classes).astype(np.float64)
    w = np.where(counts > 0, (counts.sum() / np.maximum(counts, 1)) ** power, 0.0)
    w = w / max(float((w[labels]).mean()), 1e-12)
    return torch.tensor(w, dtype=torch.float32)


def train_classifier(data: Path | list[Path], out: Path, epochs: int = 30, seed: int = 0,
                     batch_size: int = 64, lr: float = 2e-3, command: str = "",
                     limit_minutes: float | None = None, categories: list[str] | None = None,
                     balance: float = 0.0, jitter: float = 0.0,
                     merge: Path | None = None, init: Path | None = None,
                     crop_px: int | None = None, join_gate: Path | None = None) -> TrainReport:
    """AdamW with warm-up and cosine decay, label smoothing 0.05, class weights
    ``class_weights(..., balance)``, augmentation ``_augment(..., jitter)``. ``data``: one
    folder or several (each keeps its own example cache). ``merge``: a learned merge
    checkpoint whose segments the examples are (None: the rule merge's). ``init``: start from
    this classifier checkpoint's weights, with its categories and settings (fine-tuning).
    ``crop_px``: the crops' side in pixels (default 64, or the init's); the trunk ends in a
    global average pool, so an init trained at another size can be fine-tuned at this one.
    ``join_gate``: the gate of the segments' step 5 (None: every candidate joined, as before
    the gate; it needs the learned ``merge``)."""
    rank, size = distributed.world()
    gen = seed_everything(seed)
    folders = as_folders(data)
    init_ckpt = load_checkpoint(Path(init), "classifier") if init is not None else None
    if init_ckpt is not None:  # a bad init fails here, before the examples are cut
        config = ClassifierConfig(**init_ckpt.config)
    else:
        found = sorted({c for d in folders for c in scan_categories(Store(d))})
        config = ClassifierConfig(categories=categories or found)
    if crop_px is not None:
        if crop_px < 16:
            raise ValueError(f"crop_px: expected at least 16 pixels, got {crop_px}")
        config.crop_px = int(crop_px)
    merge_net = load_named_merge_net(merge)
    gate = load_join_gate_for(join_gate, merge_net)
    examples = concatenate([build_examples(d, config, merge_net=merge_net, join_gate=gate)
                            for d in folders])
    dev = distributed.device()
    model = build_crop_classifier(config)
    if init_ckpt is not None:
        load_state_strict(model, init_ckpt, init)
    model = model.to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, len(examples) // (batch_size * size))
    total = steps_per_epoch * epochs
    warmup = min(100, total // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: float(min(1.0, (s + 1) / max(1, warmup))
                             * 0.5 * (1 + np.cos(np.pi * min(s, total) / total))))
    start_epoch, history = _resume(out, model, opt, sched, gen)
    ddp = distributed.wrap(model)
    images_all = torch.from_numpy(examples.images)
    features_all = torch.from_numpy(examples.features)
    labels_all = torch.from_numpy(examples.labels)
    weights = class_weights(examples.labels, len(config.classes), balance).to(dev)
    t0 = time.perf_counter()
    for epoch in range(start_epoch, epochs):
        ddp.train()
        order = distributed.shard(torch.randperm(len(examples), generator=gen).tolist(), rank, size)
        bar = tqdm(range(steps_per_epoch), desc=f"classifier epoch {epoch + 1}/{epochs}",
                   file=sys.stderr, disable=rank != 0)
        running = []
        for step in bar:
            idx = torch.tensor(order[step * batch_size:(step + 1) * batch_size])
            images = _augment(images_all[idx].float() / 255, gen, jitter)
            logits = ddp(images.to(dev), features_all[idx].to(dev))
            loss = F.cross_entropy(logits, labels_all[idx].to(dev), weight=weights,
                                   label_smoothing=0.05)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            running.append(float(loss.detach()))
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.3f}")
        history.append(distributed.mean_over_ranks(sum(running), len(running)))
        if rank == 0:
            _save_state(out, {"model": distributed.unwrap(ddp).state_dict(),
                              "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                              "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                              "epoch": epoch + 1, "history": history})
            _save_final(out, "classifier", config.to_dict(), model, data, command, seed,
                        history, time.perf_counter() - t0, epoch + 1,
                        extra={"examples": len(examples), "balance": balance,
                               "jitter": jitter, "merge": str(merge) if merge else "rule",
                               "init": str(init) if init else None, "crop_px": config.crop_px,
                               "merge_digest": merge_net_digest(merge_net),
                               "join_gate": str(join_gate) if join_gate else None})
        if _time_is_up(t0, limit_minutes):
            if rank == 0:
                print(f"stopping after epoch {epoch + 1}: time limit of {limit_minutes} min "
                      "reached", file=sys.stderr)
            break
    distributed.barrier()
    _finish(out, rank, len(history), epochs)
    return TrainReport(out, len(history), time.perf_counter() - t0,
                       history[-1] if history else 0.0, history, rank == 0,
                       state_digest(model.state_dict()))


@torch.no_grad()
def example_accuracy(model, examples: ExampleSet) -> dict[str, float]:
    """Top-1 accuracy on the segmenter's examples (all, and those that are objects)."""
    model.eval()
    seg = examples.from_segments
    images, features = as_tensors([CropExample(i, f) for i, f in
                                   zip(examples.images[seg], examples.features[seg])])
    pred = torch.cat([model(images[k:k + 256], features[k:k + 256]).argmax(1)
                      for k in range(0, len(images), 256)]).numpy()
    truth = examples.labels[seg]
    objects = truth > 0
    return {"accuracy": float((pred == truth).mean()),
            "accuracy_objects": float((pred[objects] == truth[objects]).mean()),
            "none_recall": float((pred[~objects] == 0).mean()) if (~objects).any() else 1.0,
            "n": int(len(truth))}
