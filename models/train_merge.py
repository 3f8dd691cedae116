"""Training the learned merge step of the depth segments (``models.segment_merge``).

Examples: every pair of touching pieces that ``depth_segments.cut_pieces`` makes on a
generated scene, with its 22 features, labelled "same object" when both pieces lie mostly on
the same instance mask. A few seconds of Adam on a few ten thousand pairs; the feature
extraction (~30 ms a scene) is most of the time.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from annotator import Store

from .depth_segments import SegmentConfig, cut_pieces, piece_pair_features
from .segment_merge import MergeConfig, MergeNet, save_merge_net, same_object_targets
from .train import TrainReport, as_folders


def merge_examples(data: Path | list[Path], cfg: SegmentConfig | None = None,
                   limit: int | None = None, progress: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(features (n, 22), targets (n,)) over the scenes of one folder or several."""
    cfg = cfg or SegmentConfig()
    features, targets = [], []
    keys = [(store, k) for store in map(Store, as_folders(data)) for k in store.keys()[:limit]]
    for store, key in tqdm(keys, desc="merge examples", unit="scene", disable=not progress,
                           file=sys.stderr):
        scene, _ = store.load(key)
        instances = scene.instances()
        if instances is None:
            continue
        pieces = cut_pieces(scene.rgb(), scene.depth_m(), scene.camera, cfg)
        if pieces is None:
            continue
        pairs, f = piece_pair_features(pieces, scene.camera, cfg)
        if pairs:
            features.append(f)
            targets.append(same_object_targets(pieces.labels, instances[pieces.window], pairs))
    if not features:
        raise ValueError(f"{', '.join(map(str, as_folders(data)))}: no touching pieces in "
                         "scenes with instance masks (instances.png), nothing to learn from")
    return np.concatenate(features), np.concatenate(targets)


def fit_merge_net(features: np.ndarray, targets: np.ndarray, epochs: int = 60, seed: int = 0,
                  batch_size: int = 256, lr: float = 1e-3,
                  config: MergeConfig | None = None) -> tuple[MergeNet, list[float]]:
    """Adam on the binary cross-entropy; returns the net and the loss per epoch."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = MergeNet(config)
    x = torch.as_tensor(features, dtype=torch.float32)
    y = torch.as_tensor(targets, dtype=torch.float32)
    net.mean.copy_(x.mean(0))
    net.std.copy_(x.std(0).clamp_min(1e-6) if len(x) > 1 else torch.ones(x.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=1e-4)
    history = []
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=gen)
        total = 0.0
        for i in range(0, len(x), batch_size):
            j = perm[i:i + batch_size]
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x[j]), y[j])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(j)
        history.append(total / len(x))
    return net.eval(), history


def train_merge(data: Path | list[Path], out: Path, epochs: int = 60, seed: int = 0,
                command: str = "", progress: bool = True) -> TrainReport:
    t0 = time.perf_counter()
    features, targets = merge_examples(data, progress=progress)
    net, history = fit_merge_net(features, targets, epochs=epochs, seed=seed)
    seconds = time.perf_counter() - t0
    save_merge_net(net, out, {"data": [str(d) for d in as_folders(data)], "command": command,
                              "seed": seed, "epochs": epochs, "pairs": int(len(targets)),
                              "same_share": float(targets.mean()),
                              "seconds": round(seconds, 1)})
    return TrainReport(out, epochs, seconds, history[-1], history)
