"""Training the RGB-D segmenter (``stacklens train segmenter``): per-pixel categories and the
boundaries between touching objects, from the generator's instance masks.

Deterministic for a seed, resumable (the detector's training-state mechanism), tqdm progress.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from annotator import Store

from . import distributed
from .data import scan_categories
from .segmenter import BOUNDARY_POS_WEIGHT, SegmenterConfig, build_segmenter, segmenter_input
from .checkpoint import state_digest
from .train import (TrainReport, _finish, _resume, _save_final, _save_state, _time_is_up,
                    seed_everything)


@dataclass
class SegmenterSample:
    key: str
    image: np.ndarray  # (5, H, W) float16
    semantic: np.ndarray  # (h, w) uint8 target class (0 = background) at the output resolution
    boundary: np.ndarray  # (h, w) uint8 1 on object–object boundaries


def boundary_map(ids: np.ndarray) -> np.ndarray:
    """1 on object pixels that have a pixel of another object among their 8 neighbours."""
    big = np.where(ids > 0, ids, np.iinfo(np.int32).max).astype(np.int32)
    kernel = np.ones((3, 3), np.uint8)
    lo = cv2.erode(big.astype(np.float32), kernel)  # min over the neighbourhood
    hi = cv2.dilate(ids.astype(np.float32), kernel)  # max over the neighbourhood
    other = (lo < ids) | (hi > ids)
    return ((ids > 0) & other).astype(np.uint8)


def segmenter_targets(instances: np.ndarray, class_of_instance: dict[int, int],
                      size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Semantic (class index + 1, 0 = background) and boundary targets at ``size`` = (w, h)."""
    ids = cv2.resize(instances.astype(np.uint16), size, interpolation=cv2.INTER_NEAREST).astype(np.int32)
    lut = np.zeros(int(ids.max()) + 1, np.uint8)
    for inst, cls in class_of_instance.items():
        if inst < len(lut):
            lut[inst] = cls
    return lut[ids], boundary_map(ids)


def load_segmenter_sample(store: Store, key: str, config: SegmenterConfig) -> SegmenterSample:
    scene, labels = store.load(key)
    instances = scene.instances()
    if instances is None:
        raise ValueError(f"{store.scene_dir(key)}: instances.png: needed to train the segmenter")
    index = {c: k + 1 for k, c in enumerate(config.categories)}
    classes = {o.instance: index[o.category] for o in labels.objects
               if o.instance is not None and o.category in index}
    image = segmenter_input(scene.rgb(), scene.depth_m(), scene.camera, (config.width, config.height))
    h, w = config.output_size
    semantic, boundary = segmenter_targets(instances, classes, (w, h))
    return SegmenterSample(key, image, semantic, boundary)


def segmenter_loss(out: dict, semantic: torch.Tensor, boundary: torch.Tensor,
                   boundary_weight: float = 1.0) -> torch.Tensor:
    """Cross-entropy over categories + positive-weighted BCE on boundaries (they are rare)."""
    ce = F.cross_entropy(out["semantic"], semantic)
    bce = F.binary_cross_entropy_with_logits(out["boundary"], boundary,
                                             pos_weight=boundary.new_tensor(BOUNDARY_POS_WEIGHT))
    return ce + boundary_weight * bce


def _batch(samples: list[SegmenterSample], flips: torch.Tensor):
    x = torch.from_numpy(np.stack([s.image for s in samples])).float()
    sem = torch.from_numpy(np.stack([s.semantic for s in samples])).long()
    bnd = torch.from_numpy(np.stack([s.boundary for s in samples])).float()
    if flips.any():
        x[flips] = x[flips].flip(-1)
        sem[flips] = sem[flips].flip(-1)
        bnd[flips] = bnd[flips].flip(-1)
    return x, sem, bnd


def train_segmenter(data: Path, out: Path, epochs: int = 8, seed: int = 0, batch_size: int = 8,
                    lr: float = 2e-3, command: str = "", limit_minutes: float | None = None,
                    channels: list[int] | None = None, input_size: tuple[int, int] | None = None,
                    max_steps: int | None = None) -> TrainReport:
    """AdamW with warm-up and cosine decay, horizontal flips."""
    rank, size = distributed.world()
    gen = seed_everything(seed)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    store = Store(data)
    config = SegmenterConfig(categories=scan_categories(store))
    if channels:
        config.channels = list(channels)
    if input_size:
        config.width, config.height = input_size
    dev = distributed.device()
    model = build_segmenter(config).to(dev)
    samples = [load_segmenter_sample(store, k, config)
               for k in tqdm(store.keys(), desc="load train", unit="scene", file=sys.stderr)]
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, len(samples) // (batch_size * size))
    total = steps_per_epoch * epochs
    warmup = min(200, total // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: float(min(1.0, (s + 1) / max(1, warmup))
                             * 0.5 * (1 + np.cos(np.pi * min(s, total) / total))))
    start_epoch, history = _resume(out, model, opt, sched, gen)
    ddp = distributed.wrap(model)
    t0 = time.perf_counter()
    for epoch in range(start_epoch, epochs):
        ddp.train()
        order = distributed.shard(torch.randperm(len(samples), generator=gen).tolist(), rank, size)
        bar = tqdm(range(steps_per_epoch), desc=f"segmenter epoch {epoch + 1}/{epochs}",
                   file=sys.stderr, disable=rank != 0)
        running = []
        for step in bar:
            chosen = [samples[i] for i in order[step * batch_size:(step + 1) * batch_size]]
            flips = torch.rand(len(chosen), generator=gen) < 0.5
            x, sem, bnd = (t.to(dev) for t in _batch(chosen, flips))
            loss = segmenter_loss(ddp(x), sem, bnd)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            running.append(float(loss.detach()))
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.3f}")
            if max_steps and step + 1 >= max_steps:
                break
        history.append(distributed.mean_over_ranks(sum(running), len(running)))
        if rank == 0:
            _save_state(out, {"model": distributed.unwrap(ddp).state_dict(),
                              "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                              "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                              "epoch": epoch + 1, "history": history})
            _save_final(out, "segmenter", config.to_dict(), model, data, command, seed, history,
                        time.perf_counter() - t0, epoch + 1)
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

