"""Arm preview figures: one 5-object scene headless (wall seconds), and how often the browser
hears about the arm while it simulates (message arrival times at a headless websocket client,
app.probe, with the Robot tab playing at 1× speed).

    python benchmarks/bench_robot.py [--scene sample_scenes/val-s1-00006]
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pybullet as p

from annotator import load_labels, load_scene
from machine import describe

REPO = Path(__file__).resolve().parents[1]


def headless(scene_dir: Path, repeats: int) -> list[float]:
    from sim.sequence import make_plan, start_run

    scene = load_scene(scene_dir)
    labels = load_labels(scene_dir, scene.camera)
    client = p.connect(p.DIRECT)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = start_run(client, scene, labels, make_plan(scene, labels, "labels", "analytic"))
        summary = run.run()
        times.append(time.perf_counter() - t0)
    print(f"  {summary.markdown()}")
    return times


def browser_rate(scene_dir: Path, seconds: float) -> tuple[float, float, int]:
    """(median fps, 5th-percentile fps over 1 s windows, frames) of pose updates received."""
    from app.probe import ViserProbe
    from app.server import StackLensApp

    root = Path(tempfile.mkdtemp())
    shutil.copytree(scene_dir, root / scene_dir.name)
    app = StackLensApp(root, port=0)
    try:
        probe = ViserProbe(app.url)
        session = app.wait_for_session()
        robot = session.robot
        robot.reset()
        start = len(probe.messages())
        robot.play()
        time.sleep(seconds)
        robot.pause()
        probe.sync(session.client)
        # a drawn frame is one batch of pose updates of the arm's and the objects' nodes
        # (viser sends only what changed; one atomic() batch arrives at one time)
        arrivals = np.unique([m.time for m in probe.messages()[start:]
                              if m.type in ("SetPositionMessage", "SetOrientationMessage")
                              and str(m.fields.get("name", "")).startswith("/robot/")])
        drawn = len(robot.draw_times)
        probe.close()
    finally:
        app.stop()
        shutil.rmtree(root)
    print(f"  frames drawn by the server: {drawn} in {seconds:.0f} s; "
          f"pose batches received: {len(arrivals)}")
    if len(arrivals) < 2:
        return 0.0, 0.0, len(arrivals)
    edges = np.arange(arrivals[0], arrivals[-1], 1.0)
    per_second = np.histogram(arrivals, bins=np.r_[edges, arrivals[-1]])[0][:-1] \
        if len(edges) > 1 else np.array([len(arrivals)])
    return float(np.median(per_second)), float(np.percentile(per_second, 5)), len(arrivals)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scene", type=Path, default=REPO / "sample_scenes" / "val-s1-00006")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    print(describe())
    times = headless(args.scene, args.repeats)
    print(f"headless run of {args.scene.name} (5 objects, labelled order, analytic grasps): "
          + ", ".join(f"{t:.1f} s" for t in times))
    fps, low, n = browser_rate(args.scene, args.seconds)
    print(f"browser updates while simulating at 1×: median {fps:.0f} fps, 5th percentile "
          f"{low:.0f} fps over 1 s windows ({n} frames in {args.seconds:.0f} s)")


if __name__ == "__main__":
    main()
