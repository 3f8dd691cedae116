"""Model and Evaluate tabs through the headless websocket client (app.probe).

1. "Run model": the time from the button click a browser would send until the tab has
   *received* every message of the drawn prediction (3D boxes, arrows, labels, overlay image,
   order, tree, timings — a marker queued after them arrives last), on 640×480 sample scenes
   with the bundled detector and each bundled head, the pipeline stages itemised. The first
   run (checkpoint loading) is reported apart. Browser-side WebGL drawing is not included.
2. Evaluation of a 300-scene folder (the sample scenes repeated): the longest gap between two
   progress updates, and the time from Cancel until the evaluation has stopped.

    .venv/bin/python benchmarks/bench_model_panel.py [--runs N] [--threads T]
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

import sample_scenes  # noqa: E402
from app.model_panel import RUN  # noqa: E402
from app.probe import ViserProbe  # noqa: E402
from app.server import StackLensApp  # noqa: E402
from benchmarks.machine import describe  # noqa: E402

HEADS = ("GSAGED (bundled)", "GVMRN (bundled)", "VMRN (bundled)")
STAGES = ("features", "detection", "relations", "graph", "3d", "diff", "draw")


def bench_run_model(app: StackLensApp, runs: int) -> None:
    probe = ViserProbe(app.url)
    try:
        session = app.wait_for_session()
        model = session.model
        uuid = probe.gui_uuid("GuiButtonMessage", RUN)
        keys = app.store.keys()[:runs]
        for head in HEADS:
            model.panel.detector.value = "detector (bundled)"
            model.panel.relations.value = head
            totals, overhead, stages = [], [], {s: [] for s in STAGES}
            first = None
            for k, key in enumerate([keys[0]] + keys):
                session.show(key)
                probe.sync(session.client)
                app.cache.wait_idle()  # the neighbours' prefetch is done, as after a look
                time.sleep(0.5)
                t0 = time.perf_counter()
                probe.send_gui_value(uuid, True)  # the click
                deadline = time.monotonic() + 60
                while (model.result is None or model.result.key != key
                       or "draw" not in model.result.prediction.timings_ms):
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"no prediction on {key}: {model.last_error}")
                    time.sleep(0.002)
                arrived = probe.sync(session.client).time - t0
                timings = model.result.prediction.timings_ms
                if k == 0:
                    first = (arrived, timings.get("load", 0.0))
                    continue
                totals.append(arrived)
                overhead.append(arrived - timings["total"] / 1e3)  # all but the pipeline
                for s in STAGES:
                    stages[s].append(timings.get(s, 0.0))
            med = statistics.median(totals)
            print(f"\nRun model, detector + {head}: first click {first[0]:.2f} s "
                  f"(of which loading {first[1] / 1e3:.2f} s); then {len(totals)} scenes: "
                  f"median {med:.2f} s, max {max(totals):.2f} s click → all drawn; "
                  f"app overhead (everything but Pipeline.predict) median "
                  f"{statistics.median(overhead):.2f} s")
            print("  stages (median ms): " + " · ".join(
                f"{s} {statistics.median(v):.0f}" for s, v in stages.items()))
    finally:
        probe.close()


def bench_evaluate(folder: Path, wait_s: float) -> None:
    app = StackLensApp(folder, port=0)
    probe = ViserProbe(app.url)
    try:
        session = app.wait_for_session()
        session.model.panel.detector.value = "detector (bundled)"
        session.model.panel.relations.value = "GSAGED (bundled)"
        ev = session.evaluate
        t0 = time.perf_counter()
        future = ev.start()
        time.sleep(wait_s)
        t_cancel = time.perf_counter()
        ev.cancel()
        result = future.result(timeout=60)
        stopped = time.perf_counter() - t_cancel
        times = [t0] + ev.progress_times
        gaps = [b - a for a, b in zip(times, times[1:])]
        n = result.metrics["n_images"]
        print(f"\nEvaluate {len(app.store.keys())} scenes (detector + GSAGED): cancelled after "
              f"{n} scenes in {t_cancel - t0:.1f} s; progress updates: {len(gaps)}, "
              f"longest gap {max(gaps):.2f} s, median {statistics.median(gaps):.2f} s; "
              f"Cancel → stopped in {stopped:.2f} s")
    finally:
        probe.close()
        app.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8, help="scenes per head")
    parser.add_argument("--threads", type=int, default=None, help="torch threads")
    parser.add_argument("--eval-seconds", type=float, default=20.0,
                        help="how long the evaluation runs before Cancel")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(describe())
    with tempfile.TemporaryDirectory() as tmp:
        scenes = Path(tmp) / "scenes"
        shutil.copytree(sample_scenes.path(), scenes,
                        ignore=shutil.ignore_patterns("*.py", "*.md", "__pycache__", ".*"))
        app = StackLensApp(scenes, port=0)
        try:
            bench_run_model(app, args.runs)
        finally:
            app.stop()
        many = Path(tmp) / "many"
        keys = sorted(p.name for p in scenes.iterdir() if p.is_dir())
        for i in range(300):
            shutil.copytree(scenes / keys[i % len(keys)], many / f"{i:03d}-{keys[i % len(keys)]}")
        bench_evaluate(many, args.eval_seconds)


if __name__ == "__main__":
    main()
