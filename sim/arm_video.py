"""Frames of a finished arm run rendered with TinyRenderer (CPU), for a GIF or an MP4.

The run's world is posed at each recorded frame (objects teleported, joints reset — no
physics) and rendered from a view that shows the pile, the arm and the bin.
"""
from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import pybullet as p

from .arm import ArmFrame, ArmRun
from .camera import View, look_at
from .render import render

VIDEO_SIZE = (320, 240)
VIDEO_FPS = 10


def overview(run: ArmRun, size: tuple[int, int] = VIDEO_SIZE) -> View:
    """A view from the table's far side, a little above: pile, arm and bin in one picture."""
    target = (run.centre + np.r_[run.bin_centre, 0.0] + np.asarray(run.base)) / 3 + [0, 0, 0.1]
    eye = run.centre + np.array([1.2, -0.6, 0.9])
    return View(look_at(eye, target), 50.0, size[0], size[1], 0.05, 5.0)


def pose_world(run: ArmRun, frame: ArmFrame) -> None:
    """Put the run's bodies where they were at ``frame`` (no stepping)."""
    client = run.client
    body = run.world.body_of()
    for object_id, (position, quat) in frame.poses.items():
        if object_id in body:
            p.resetBasePositionAndOrientation(body[object_id], position, quat,
                                              physicsClientId=client)
    index = {name: j for j, name in run.panda.joint_names.items()}
    for name, value in frame.joints.items():
        p.resetJointState(run.panda.body, index[name], value, physicsClientId=client)


def render_frames(run: ArmRun, frames: Sequence[ArmFrame], fps: int = VIDEO_FPS,
                  size: tuple[int, int] = VIDEO_SIZE, max_frames: int = 200) -> list[np.ndarray]:
    """RGB images of ``frames`` resampled to ``fps`` of simulated time (at most
    ``max_frames``; longer runs are sampled more sparsely)."""
    if not frames:
        return []
    times = np.array([f.t for f in frames])
    n = int(min(max_frames, max(2, (times[-1] - times[0]) * fps + 1)))
    picks = np.searchsorted(times, np.linspace(times[0], times[-1], n))
    view = overview(run, size)
    out = []
    for k in picks:
        pose_world(run, frames[min(int(k), len(frames) - 1)])
        out.append(render(run.client, view, None, {}).rgb)
    return out


def encode(images: Sequence[np.ndarray], fmt: str = "gif", fps: int = VIDEO_FPS) -> bytes:
    """A GIF (or MP4 when an ffmpeg backend is installed) of ``images``."""
    import imageio.v3 as iio

    buf = io.BytesIO()
    if fmt == "gif":
        iio.imwrite(buf, np.stack(images), extension=".gif", duration=1000 / fps, loop=0)
    else:
        iio.imwrite(buf, np.stack(images), extension=f".{fmt}", fps=fps)
    return buf.getvalue()
