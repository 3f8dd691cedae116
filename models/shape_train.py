"""Training and evaluation of the 3D nets on voxel examples (partial → complete, complete →
contact region), with the reference metrics: Jaccard of sigmoid > 0.5 against the truth for
completion; IoU, precision and recall on the object's surface voxels for grasp areas.
"""
from __future__ import annotations

import io
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from annotator.atomic import write_bytes_atomic
from annotator.voxel_grid import surface_voxels

from .shape_nets import (ShapeNetConfig, build_shape_net, positive_weighted_bce,
                         with_seen_free_input, widen_shape_net)
from .shape_stage import (COMPLETION_MIRROR, THRESHOLD, as_net_input, calibrated_threshold,
                          completion_input, predict_logits)
from .train import TrainReport, _save_final, seed_everything

# Completion: occupied voxels are ~5 % of the grid. Areas: the loss counts surface voxels only
# (ContactDB's ignore index for the rest), of which ~12 % are contacts here; ContactDB's [1, 10]
# made every surface voxel a contact, 3 roughly balances the two classes.
POS_WEIGHT = {"completion": 2.0, "areas": 3.0}
# Contact thresholds tried on the validation set (the areas net's base rate is well below 0.5).
THRESHOLD_CANDIDATES = tuple(round(0.05 * k, 2) for k in range(1, 20))
# Occupancy thresholds tried for the completion (its positive-weighted loss leans high).
COMPLETION_CANDIDATES = tuple(round(0.05 * k, 2) for k in range(6, 17))


@dataclass
class ShapeExamples:
    """One row per object view: the observed grid, the true solid, the true contact region."""

    partial: np.ndarray  # (N, 40, 40, 40) bool
    full: np.ndarray  # (N, 40, 40, 40) bool
    contacts: np.ndarray  # (N, 40, 40, 40) bool, on full's surface; empty rows: no grasps
    split: list[str]  # catalog split of the object's variant
    scene: list[str]
    object_id: list[int]
    variant: list[str] = field(default_factory=list)
    # (N, 40, 40, 40) bool, the voxels the camera saw through (None in caches from before)
    free: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.partial)

    @property
    def has_contacts(self) -> np.ndarray:
        return self.contacts.reshape(len(self), -1).any(axis=1)

    def save(self, path: Path) -> None:
        buf = io.BytesIO()
        np.savez_compressed(buf, partial=np.packbits(self.partial.reshape(len(self), -1), axis=1),
                            full=np.packbits(self.full.reshape(len(self), -1), axis=1),
                            contacts=np.packbits(self.contacts.reshape(len(self), -1), axis=1),
                            split=np.array(self.split), scene=np.array(self.scene),
                            object_id=np.array(self.object_id, dtype=np.int64),
                            variant=np.array(self.variant),
                            **({} if self.free is None else
                               {"free": np.packbits(self.free.reshape(len(self), -1), axis=1)}))
        write_bytes_atomic(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path: Path, size: int = 40) -> "ShapeExamples":
        with np.load(path, allow_pickle=False) as z:
            n = len(z["object_id"])

            def unpack(name: str) -> np.ndarray:
                return np.unpackbits(z[name], axis=1, count=size ** 3).reshape(n, size, size, size
                                                                                ).astype(bool)

            return cls(unpack("partial"), unpack("full"), unpack("contacts"),
                       z["split"].tolist(), z["scene"].tolist(), z["object_id"].tolist(),
                       z["variant"].tolist(), unpack("free") if "free" in z.files else None)

    @classmethod
    def concatenate(cls, parts: list["ShapeExamples"]) -> "ShapeExamples":
        free = (np.concatenate([p.free for p in parts])
                if all(p.free is not None for p in parts) else None)
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                     ("partial", "full", "contacts")),
                   *([x for p in parts for x in getattr(p, f)] for f in
                     ("split", "scene", "object_id", "variant")), free)

    def completion_input(self, net: torch.nn.Module, rows: np.ndarray | None = None
                         ) -> np.ndarray:
        """What the completion ``net`` reads of these views (all, or ``rows``)."""
        rows = np.arange(len(self)) if rows is None else rows
        free = None if self.free is None else self.free[rows]
        return completion_input(self.partial[rows], free, net)


def _inputs_targets(ex: ShapeExamples, net: torch.nn.Module
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(inputs, targets, rows) of the examples a completion or areas ``net`` learns from."""
    if net.config.kind == "completion":
        return ex.completion_input(net), ex.full, np.arange(len(ex))
    rows = np.flatnonzero(ex.has_contacts)
    return ex.full[rows], ex.contacts[rows], rows


def train_shape_net(examples: ShapeExamples, kind: str, out: Path, epochs: int = 10,
                    seed: int = 0, lr: float = 3e-3, batch_size: int = 16,
                    widths: tuple[int, int] = (8, 16), data: Path | str = "",
                    command: str = "", limit_minutes: float | None = None,
                    augment: bool = True, max_steps: int | None = None,
                    init: Path | None = None, pos_weight: float | None = None,
                    seen_free: bool = False, widen: tuple[int, int] | None = None
                    ) -> TrainReport:
    """Adam + cosine decay, positive-weighted BCE; mirror flips of the grid's x axis
    (left–right in the image, which keeps the viewing ray) as augmentation. ``pos_weight``:
    the BCE weight of positives (default POS_WEIGHT[kind]). ``seen_free``: the completion
    also reads the voxels the camera saw through (a one-channel ``init`` is widened with
    :func:`models.shape_nets.with_seen_free_input`; a two-channel one keeps reading them).
    ``widen``: the ``init`` net is first widened to these channels
    (:func:`models.shape_nets.widen_shape_net`)."""
    gen = seed_everything(seed)
    if seen_free and kind != "completion":
        raise ValueError("only the completion net reads the seen-free voxels")
    config = ShapeNetConfig(kind=kind, widths=tuple(widths), in_channels=2 if seen_free else 1)
    net = build_shape_net(config)
    if init is not None:  # continue from a checkpoint (a run split into several sittings)
        from .shape_stage import load_shape_net

        net, config, _ = load_shape_net(init, kind)
        if seen_free and config.in_channels == 1:
            net = with_seen_free_input(net)
            config = net.config
        if widen is not None and tuple(widen) != config.widths:
            net = widen_shape_net(net, widen)
            config = net.config
    elif widen is not None:
        raise ValueError("--widen widens the --init checkpoint's net: give --init")
    if config.in_channels == 2 and examples.free is None:
        raise ValueError("the examples lack the seen-free voxels (a cache from before: "
                         "delete DATA/.shape-examples.npz to rebuild it)")
    x_all, y_all, _ = _inputs_targets(examples, net)
    if not len(x_all):
        raise ValueError(f"no training examples for the {kind} network"
                         + (" (no object has grasp contacts: label grasps first)"
                            if kind == "areas" else ""))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    steps = max(1, int(np.ceil(len(x_all) / batch_size)))
    if max_steps:  # a short run: fewer epochs of at most max_steps steps in all
        epochs = min(epochs, int(np.ceil(max_steps / steps)))
        steps = min(steps, max_steps)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps * epochs)
    history: list[float] = []
    history_steps: list[float] = []
    t0 = time.perf_counter()
    done = 0
    for epoch in range(epochs):
        net.train()
        order = torch.randperm(len(x_all), generator=gen).numpy()
        running = []
        bar = tqdm(range(steps), desc=f"{kind} epoch {epoch + 1}/{epochs}", file=sys.stderr)
        for step in bar:
            idx = np.sort(order[step * batch_size:(step + 1) * batch_size])
            x = as_net_input(x_all[idx])
            y = torch.from_numpy(y_all[idx].astype(np.float32))[:, None]
            if augment and bool(torch.rand(1, generator=gen) < 0.5):
                x, y = x.flip(2), y.flip(2)
            mask = None
            if kind == "areas":  # contacts live on the surface: ignore every other voxel
                mask = torch.from_numpy(np.stack([surface_voxels(g) for g in x[:, 0].numpy() > 0.5]
                                                 ).astype(np.float32))[:, None]
            loss = positive_weighted_bce(net(x), y, pos_weight or POS_WEIGHT[kind], mask)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            running.append(float(loss.detach()))
            history_steps.append(running[-1])
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.4f}")
            if limit_minutes is not None and (time.perf_counter() - t0) / 60 >= limit_minutes:
                break  # out of time: save what was learned so far
        history.append(float(np.mean(running)))
        done = epoch + 1
        _save_final(out, "shape", config.to_dict(), net, Path(str(data)), command, seed, history,
                    time.perf_counter() - t0, done, {"n_examples": int(len(x_all)),
                                                      "widths": list(config.widths),
                                                      "pos_weight": pos_weight or POS_WEIGHT[kind],
                                                      "steps": len(history_steps)})
        if limit_minutes is not None and (time.perf_counter() - t0) / 60 >= limit_minutes:
            print(f"stopping after epoch {done}: time limit of {limit_minutes} min reached",
                  file=sys.stderr)
            break
    return TrainReport(out, done, time.perf_counter() - t0, history[-1], history)


# -- metrics -----------------------------------------------------------------------------------
def jaccard(pred: np.ndarray, truth: np.ndarray) -> float:
    """IoU of two boolean grids (1.0 when both are empty)."""
    union = np.logical_or(pred, truth).sum()
    return float(np.logical_and(pred, truth).sum() / union) if union else 1.0


def _batched(net: torch.nn.Module, grids: np.ndarray, mirror: bool = False
             ) -> tuple[np.ndarray, float]:
    """Probabilities of every grid and the mean milliseconds per grid (batch of one, as in the
    pipeline; ``mirror`` as :func:`models.shape_stage.predict_logits`)."""
    out = np.empty((len(grids),) + grids.shape[-3:], dtype=np.float32)
    t0 = time.perf_counter()
    for k in tqdm(range(len(grids)), desc="predict", unit="object", file=sys.stderr,
                  disable=len(grids) < 20):
        out[k] = predict_logits(net, grids[k:k + 1], mirror)[0]
    return out, (time.perf_counter() - t0) * 1e3 / max(1, len(grids))


def variant_category(variant: str) -> str:
    """The category of a catalog variant name ("bowl-val-0" → "bowl"; the catalog names every
    variant after its category)."""
    return variant.split("-", 1)[0]


def _mean_by(values: np.ndarray, keys: list[str]) -> dict[str, float]:
    """Mean of ``values`` per key, keys sorted."""
    keys_arr = np.array(keys)
    return {k: round(float(values[keys_arr == k].mean()), 4) for k in sorted(set(keys))}


def evaluate_completion(net: torch.nn.Module, examples: ShapeExamples,
                        mirror: bool = COMPLETION_MIRROR, threshold: float | None = None) -> dict:
    """Mean Jaccard over objects, overall, by the object's catalog split and by category, at
    ``threshold`` (default: the one the net was calibrated with, see
    :func:`choose_completion_threshold`)."""
    threshold = calibrated_threshold(net) if threshold is None else threshold
    prob, ms = _batched(net.eval(), examples.completion_input(net), mirror)
    ious = np.array([jaccard(p > threshold, t) for p, t in zip(prob, examples.full)])
    observed = np.array([jaccard(p, t) for p, t in zip(examples.partial, examples.full)])
    return {"iou": round(float(ious.mean()), 4) if len(ious) else None,
            "iou_by_split": _mean_by(ious, examples.split),
            "iou_by_category": _mean_by(ious, [variant_category(v) for v in examples.variant]),
            "n": int(len(ious)),
            "iou_observed_only": round(float(observed.mean()), 4) if len(ious) else None,
            "threshold": threshold, "mirror": mirror, "ms_per_object": round(ms, 2)}


def area_scores(prob: np.ndarray, shape: np.ndarray, truth: np.ndarray,
                threshold: float = THRESHOLD) -> tuple[int, int, int]:
    """(tp, fp, fn) of the contacts predicted on the surface voxels of ``shape`` (the net's
    input) against the true contact region ``truth`` (on the true shape's surface)."""
    pred = (prob > threshold) & surface_voxels(shape)
    gt = truth
    return int((pred & gt).sum()), int((pred & ~gt).sum()), int((~pred & gt).sum())


def _area_probabilities(net: torch.nn.Module, examples: ShapeExamples,
                        completion: torch.nn.Module | None) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray, float]:
    """(input shapes, contact probabilities, true contacts, ms per object) of the objects with
    grasp contacts; the input is the true shape or, with ``completion``, the completed view."""
    rows = np.flatnonzero(examples.has_contacts)
    shapes = examples.full[rows]
    if completion is not None:
        shapes = (_batched(completion.eval(), examples.completion_input(completion, rows),
                           COMPLETION_MIRROR)[0]
                  > calibrated_threshold(completion))
    prob, ms = _batched(net.eval(), shapes)
    return shapes, prob, examples.contacts[rows], ms


def _summed_scores(shapes: np.ndarray, prob: np.ndarray, truth: np.ndarray,
                   threshold: float) -> dict:
    tp = fp = fn = 0
    for p, s, t in zip(prob, shapes, truth):
        a, b, c = area_scores(p, s, t, threshold)
        tp, fp, fn = tp + a, fp + b, fn + c
    return {"iou": round(tp / max(1, tp + fp + fn), 4), "precision": round(tp / max(1, tp + fp), 4),
            "recall": round(tp / max(1, tp + fn), 4)}


def evaluate_areas(net: torch.nn.Module, examples: ShapeExamples,
                   completion: torch.nn.Module | None = None,
                   threshold: float | None = None) -> dict:
    """IoU, precision, recall of the contact region on the true shape's surface voxels, summed
    over objects with grasp contacts; the net's input is the true complete shape, or, with
    ``completion``, the completed partial view (the pipeline's chain). ``threshold``: default
    the one the net was calibrated with (see :func:`choose_area_threshold`)."""
    if not examples.has_contacts.any():
        return {"iou": None, "precision": None, "recall": None, "n": 0, "ms_per_object": None}
    threshold = calibrated_threshold(net) if threshold is None else threshold
    shapes, prob, truth, ms = _area_probabilities(net, examples, completion)
    scores = _summed_scores(shapes, prob, truth, threshold)
    surfaces = examples.full[examples.has_contacts]
    surface_share = float(np.mean([t[surface_voxels(s)].mean() for s, t in zip(surfaces, truth)]))
    return {**scores, "threshold": threshold, "n": int(len(prob)),
            "input": "completed" if completion is not None else "ground-truth shape",
            "contact_share_of_surface": round(surface_share, 4), "ms_per_object": round(ms, 2)}


def choose_area_threshold(net: torch.nn.Module, examples: ShapeExamples,
                          candidates: tuple[float, ...] = THRESHOLD_CANDIDATES
                          ) -> tuple[float, list[dict]]:
    """The contact threshold with the highest summed IoU on ``examples`` (a validation set,
    true-shape input), and the IoU / precision / recall at every candidate."""
    if not examples.has_contacts.any():
        raise ValueError("no validation object has grasp contacts: label grasps first")
    shapes, prob, truth, _ = _area_probabilities(net, examples, None)
    curve = [{"threshold": t, **_summed_scores(shapes, prob, truth, t)} for t in candidates]
    best = max(curve, key=lambda row: row["iou"])
    return float(best["threshold"]), curve


def choose_completion_threshold(net: torch.nn.Module, examples: ShapeExamples,
                                candidates: tuple[float, ...] = COMPLETION_CANDIDATES,
                                mirror: bool = COMPLETION_MIRROR) -> tuple[float, list[dict]]:
    """The occupancy threshold with the highest mean Jaccard on ``examples`` (a validation
    set), and the mean Jaccard at every candidate."""
    if not len(examples):
        raise ValueError("no validation object views")
    prob, _ = _batched(net.eval(), examples.completion_input(net), mirror)
    curve = [{"threshold": t, "iou": round(float(np.mean([jaccard(p > t, g) for p, g in
                                                           zip(prob, examples.full)])), 4)}
             for t in candidates]
    best = max(curve, key=lambda row: row["iou"])
    return float(best["threshold"]), curve


def calibrate_checkpoint(path: Path, kind: str, examples: ShapeExamples, data: str = "") -> dict:
    """Choose a completion or areas net's threshold on ``examples`` (:func:`choose_completion_
    threshold`, :func:`choose_area_threshold`) and store it in the checkpoint's config, with the
    validation curve in its metadata; returns the chosen row of the curve."""
    from .checkpoint import load_checkpoint, save_checkpoint
    from .shape_stage import load_shape_net

    net, _, _ = load_shape_net(path, kind)
    if kind == "completion":
        threshold, curve = choose_completion_threshold(net, examples)
        n, extra = len(examples), {"mirror": COMPLETION_MIRROR}
    else:
        threshold, curve = choose_area_threshold(net, examples)
        n, extra = int(examples.has_contacts.sum()), {}
    ckpt = load_checkpoint(Path(path), "shape")
    ckpt.config["threshold"] = threshold
    ckpt.metadata["threshold_choice"] = {"data": data, "n": n, **extra, "curve": curve}
    save_checkpoint(Path(path), ckpt)
    return next(row for row in curve if row["threshold"] == threshold)
