"""``stacklens train grasps``: GR-ConvNet or GG-CNN on the grasp rectangles of labelled scenes.

Adam, batch 8 (reference), targets as reference/grasp-nets.md; augmentation by crop zoom and
shift, quarter turns and mirroring. Deterministic given the seed and resumable like the other
training commands (models.train): a state file next to the output is written every epoch.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from annotator import Camera, Grasp, Store

from .checkpoint import load_checkpoint, load_state_strict
from .grasp_input import CropWindow, augment, network_input, scene_crop
from .grasp_maps import grasp_targets
from .grasp_nets import GraspNetConfig, build_grasp_net, grasp_loss
from .grasp_widen import widen_grconvnet
from .train import (TrainReport, _finish, _resume, _save_final, _save_state, as_folders,
                    seed_everything)

DEFAULT_INPUT_SIZE = 160  # network input pixels of a new net (the bundled ones use 96)
DEFAULT_CHANNELS = 16  # GR-ConvNet width of a new net (the reference's is 32)
WIDEN_NOISE = 0.01  # noise on a widened init's copied channels, share of the weights' spread
JITTER_EXTENT = 1.45  # stored region around the crop: room for the largest zoom and shift


@dataclass
class GraspSample:
    """One scene's training material, cut to the region that jittered crops can reach."""

    key: str
    camera: Camera  # of the region: the principal point moved with the cut
    rgb: np.ndarray | None  # (h, w, 3) uint8 region, None for depth-only networks
    depth_m: np.ndarray  # (h, w) float32 region
    window: CropWindow  # the scene crop, in region coordinates
    grasps: list[Grasp]  # region coordinates


def load_grasp_sample(store: Store, key: str, config: GraspNetConfig) -> GraspSample | None:
    """The scene's sample, or None when it has no grasp labels."""
    scene, labels = store.load(key)
    grasps = [g for o in labels.objects for g in o.grasps]
    if not grasps:
        return None
    boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
    depth = scene.depth_m()
    win = scene_crop(boxes, depth.shape, config.input_size, config.crop_margin)
    half = win.side * JITTER_EXTENT / 2
    cx, cy = win.x0 + win.side / 2, win.y0 + win.side / 2
    h, w = depth.shape
    x0, y0 = max(int(cx - half), 0), max(int(cy - half), 0)
    x1, y1 = min(int(np.ceil(cx + half)), w), min(int(np.ceil(cy + half)), h)
    rgb = scene.rgb()[y0:y1, x0:x1].copy() if config.input == "rgbd" else None
    K = scene.camera.K.copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    camera = replace(scene.camera, K=K, width=x1 - x0, height=y1 - y0)
    shift = lambda g: Grasp(g.cx - x0, g.cy - y0, g.w, g.h, g.theta_deg)  # noqa: E731
    return GraspSample(key, camera, rgb, depth[y0:y1, x0:x1].copy(),
                       CropWindow(win.x0 - x0, win.y0 - y0, win.side, win.size),
                       [shift(g) for g in grasps])


def load_grasp_samples(data: Path | list[Path], config: GraspNetConfig) -> list[GraspSample]:
    """The scenes with grasp labels of one folder or several, in order."""
    samples: list[GraspSample] = []
    for folder in as_folders(data):
        store = Store(folder)
        found = [load_grasp_sample(store, k, config)
                 for k in tqdm(store.keys(), desc="load grasps", unit="scene", file=sys.stderr)]
        found = [s for s in found if s is not None]
        if not found:
            raise ValueError(f"{folder}: no scene has grasp labels (labels.json "
                             f"objects[].grasps); run `stacklens label-grasps {folder}` first")
        samples += found
    return samples


def training_pair(s: GraspSample, config: GraspNetConfig, rng: np.random.Generator | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(input, target) of one sample; augmented when ``rng`` is given."""
    win = s.window.jittered(rng) if rng is not None else s.window
    x = network_input(s.rgb, s.depth_m, s.camera, win, config.input)
    S = config.input_size
    t = grasp_targets([win.to_network(g) for g in s.grasps], (S, S), config.max_width_px)
    if rng is not None:
        x, t = augment(x, t, int(rng.integers(4)), bool(rng.integers(2)))
    return x, t


def fit_grasp_net(samples: list[GraspSample], config: GraspNetConfig, out: Path, epochs: int,
                  seed: int = 0, lr: float = 1e-3, batch_size: int = 8,
                  data: Path | list[Path] | str = "",
                  command: str = "", limit_minutes: float | None = None, augmentation: bool = True,
                  progress: bool = True, init: Path | None = None) -> TrainReport:
    """``init``: start from this grasp checkpoint's weights (same architecture, or a narrower
    GR-ConvNet, which is widened to ``config.channels``; the schedule starts anew at ``lr``)."""
    gen = seed_everything(seed)
    net = build_grasp_net(config)
    if init is not None:
        net = _initial_net(Path(init), config, seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    start_epoch, history = _resume(out, net, opt, sched, gen)
    t0 = time.perf_counter()
    for epoch in range(start_epoch, epochs):
        net.train()
        rng = np.random.default_rng([seed, epoch]) if augmentation else None  # resumable
        order = torch.randperm(len(samples), generator=gen).tolist()
        running: list[float] = []
        bar = tqdm(range(0, len(order), batch_size), desc=f"{config.arch} epoch {epoch + 1}/{epochs}",
                   file=sys.stderr, disable=not progress)
        for start in bar:
            pairs = [training_pair(samples[i], config, rng) for i in order[start:start + batch_size]]
            x = torch.from_numpy(np.stack([p[0] for p in pairs]))
            y = torch.from_numpy(np.stack([p[1] for p in pairs]))
            loss = grasp_loss(net(x), y, config.arch, config.grasp_pixels_only)
            opt.zero_grad()
            loss.backward()
            opt.step()
            running.append(float(loss.detach()))
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.4f}")
        sched.step()
        history.append(float(np.mean(running)))
        _save_state(out, {"model": net.state_dict(), "optimizer": opt.state_dict(),
                          "scheduler": sched.state_dict(), "generator": gen.get_state(),
                          "torch_rng": torch.get_rng_state(), "epoch": epoch + 1, "history": history})
        _save_final(out, "grasps", config.to_dict(), net, data, command, seed, history,
                    time.perf_counter() - t0, epoch + 1,
                    {"n_scenes": len(samples), "lr": lr, "init": str(init) if init else None})
        if limit_minutes is not None and (time.perf_counter() - t0) / 60 >= limit_minutes:
            print(f"stopping after epoch {epoch + 1}: time limit of {limit_minutes} min reached",
                  file=sys.stderr)
            break
    _finish(out, 0, len(history), epochs)
    return TrainReport(out, len(history), time.perf_counter() - t0,
                       history[-1] if history else 0.0, history)


def _initial_net(init: Path, config: GraspNetConfig, seed: int) -> torch.nn.Module:
    """The net to fine-tune: ``init``'s weights, widened when ``config`` asks for a wider
    GR-ConvNet than ``init`` is (models.grasp_widen)."""
    ckpt = load_checkpoint(init, "grasps")
    init_config = GraspNetConfig(**ckpt.config)
    widen = (config.arch == init_config.arch == "grconvnet"
             and init_config.channels < config.channels)
    net = build_grasp_net(init_config if widen else config)
    load_state_strict(net, ckpt, init)
    return widen_grconvnet(net, config.channels, noise=WIDEN_NOISE, seed=seed) if widen else net


def train_grasps(data: Path | list[Path], out: Path, arch: str = "grconvnet", epochs: int = 30,
                 seed: int = 0, channels: int | None = None, input_size: int | None = None,
                 lr: float = 1e-3, command: str = "", limit_minutes: float | None = None,
                 grasp_pixels_only: bool = False, init: Path | None = None) -> TrainReport:
    """``input_size``: network input pixels (default :data:`DEFAULT_INPUT_SIZE`).
    ``channels``: GR-ConvNet width (default 16, or the init's).
    ``init``: fine-tune this checkpoint; its architecture settings (arch, channels, loss)
    replace the arguments, and so does its input size unless ``input_size`` is given (both
    nets are fully convolutional, so they can be fine-tuned on larger crops), and its width
    unless a larger ``channels`` is given (a GR-ConvNet init is then widened)."""
    config = GraspNetConfig(arch=arch, channels=channels or DEFAULT_CHANNELS,
                            input_size=input_size or DEFAULT_INPUT_SIZE,
                            grasp_pixels_only=grasp_pixels_only)
    if init is not None:
        from .grasp_predict import load_grasp_net

        config = load_grasp_net(init)[1]  # a bad init fails here, before the data is read
        if input_size is not None:
            config = replace(config, input_size=input_size)
        if channels is not None and channels != config.channels:
            if config.arch != "grconvnet" or channels < config.channels:
                raise ValueError(f"--channels {channels}: an init can only be widened, and only "
                                 f"a GR-ConvNet ({init} is a {config.channels}-channel "
                                 f"{config.arch})")
            config = replace(config, channels=channels)
    build_grasp_net(config)  # an unknown arch fails before the data is read
    samples = load_grasp_samples(data, config)
    return fit_grasp_net(samples, config, out, epochs, seed, lr, data=data, command=command,
                         limit_minutes=limit_minutes, init=init)
