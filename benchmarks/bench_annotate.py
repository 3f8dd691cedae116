"""Annotate-tab speed (targets: an edit's arrow, tree and order reach the tab in ≤ 100 ms; the
scene list of a 10 000-scene folder filters by status in ≤ 200 ms).

edit    A headless websocket client (app.probe) acts as the labeller's tab: it picks the
        child in the "Object" list and the parent in the "Rests on" list, exactly the GUI
        messages a browser sends. Timed from sending the parent's choice until the tab has
        received the new manipulation order, which the server sends after the arrows, boxes,
        labels and the object list (one ordered stream per tab). Each edit is then undone.
        The same is timed for undo (from the call until the order arrived).
filter  A folder of 10 000 scene folders (scene.json + labels.json with random statuses).
        Timed from the filter choice until the probe received the new scene list.

    .venv/bin/python benchmarks/bench_annotate.py [--edits 30] [--scenes 10000]
"""
from __future__ import annotations

import argparse
import json
import random
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from annotator import RelationError, RelationGraph, edits, load_labels  # noqa: E402
from app.probe import ViserProbe  # noqa: E402
from app.server import StackLensApp  # noqa: E402
from app.text_views import order_markdown  # noqa: E402
from app.workflow import FILTERS  # noqa: E402
from machine import describe  # noqa: E402

ORDER = "**Manipulation order:**"


def _figures(ms: list[float]) -> str:
    ms = sorted(ms)
    p95 = ms[min(len(ms) - 1, int(round(0.95 * (len(ms) - 1))))]
    return (f"median {statistics.median(ms):6.1f} ms · p95 {p95:6.1f} ms · max {ms[-1]:6.1f} ms "
            f"(n={len(ms)})")


def _open_tab(app: StackLensApp):
    before = app.newest_client_id()
    probe = ViserProbe(app.url)
    return probe, app.wait_for_session(newer_than=before)


def _order_update(start: int):
    def match(m) -> bool:
        return m.type == "GuiUpdateMessage" and str(
            m.fields.get("updates", {}).get("_markdown", "")).startswith(ORDER)
    return match


def bench_edits(n: int) -> None:
    folder = Path(tempfile.mkdtemp(prefix="stacklens-bench-annotate-"))
    src = ROOT / "sample_scenes" / "test-s2-00003"  # 7 objects, 640×480
    shutil.copytree(src, folder / src.name)
    app = StackLensApp(folder, port=0)
    probe, tab = _open_tab(app)
    try:
        labels = tab.annotate.editor.labels
        # edits that change the order text (viser sends nothing for an unchanged one)
        before = order_markdown(labels, RelationGraph.from_labels(labels))
        pairs = []
        for c in labels.object_ids:
            for p in labels.object_ids:
                try:
                    new = edits.add_relations(labels, c, [p])
                except RelationError:
                    continue
                if order_markdown(new, RelationGraph.from_labels(new)) != before:
                    pairs.append((c, p))
        object_uuid = probe.gui_uuid("GuiDropdownMessage", "Object")
        parent_uuid = probe.gui_uuid("GuiDropdownMessage", "Rests on")
        name = {o.id: f"#{o.id} {o.category}" for o in labels.objects}
        add_ms, undo_ms = [], []
        for k in range(n):
            c, p = pairs[k % len(pairs)]
            tab.annotate.cancel()
            probe.sync(tab.client)
            probe.send_gui_value(object_uuid, name[c])
            deadline = time.monotonic() + 5
            while tab.annotate.selection.pending_child != c and time.monotonic() < deadline:
                time.sleep(0.001)
            probe.sync(tab.client)
            start = len(probe.messages())
            t0 = time.perf_counter()
            probe.send_gui_value(parent_uuid, name[p])
            got = probe.wait_for(_order_update(start), start=start)
            add_ms.append(1000 * (got.time - t0))
            assert any(r.child == c and r.parent == p
                       for r in load_labels(folder / src.name).relations)
            probe.sync(tab.client)
            start = len(probe.messages())
            t0 = time.perf_counter()
            tab.annotate.undo()
            got = probe.wait_for(_order_update(start), start=start)
            undo_ms.append(1000 * (got.time - t0))
        print(f"edit  'rests on' via the GUI → order in the tab: {_figures(add_ms)}")
        print(f"undo  → order in the tab:                        {_figures(undo_ms)}")
    finally:
        probe.close()
        app.stop()
        shutil.rmtree(folder, ignore_errors=True)


def bench_filter(n_scenes: int, rounds: int = 5) -> None:
    folder = Path(tempfile.mkdtemp(prefix="stacklens-bench-filter-"))
    rng = random.Random(0)
    statuses = ("unlabeled", "labeled", "reviewed", "returned")
    t0 = time.perf_counter()
    for k in range(n_scenes):
        d = folder / f"scene-{k:05d}"
        d.mkdir()
        (d / "scene.json").write_text('{"schema": "stacklens.scene/1"}')
        status = rng.choice(statuses)
        (d / "labels.json").write_text(json.dumps({
            "schema": "stacklens.labels/1", "objects": [], "relations": [], "status": status,
            **({"review_comment": "fix"} if status == "returned" else {})}))
    print(f"filter: wrote {n_scenes} scene folders in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    app = StackLensApp(folder, port=0)
    print(f"filter: app start incl. reading every status: {time.perf_counter() - t0:.2f} s")
    probe, tab = _open_tab(app)
    try:
        dropdown = probe.gui_uuid("GuiDropdownMessage", "Scene")
        times = {s: [] for s in FILTERS}
        for _ in range(rounds):
            for status in (*FILTERS[1:], FILTERS[0]):
                probe.sync(tab.client)
                start = len(probe.messages())
                t0 = time.perf_counter()
                tab.set_status_filter(status)
                want = len(tab._keys)
                got = probe.wait_for(lambda m: m.type == "GuiUpdateMessage"
                                     and m.fields.get("uuid") == dropdown
                                     and len(m.fields.get("updates", {}).get("options", ()))
                                     == max(want, 1), start=start)
                times[status].append(1000 * (got.time - t0))
        for status, ms in times.items():
            print(f"filter {status:9s} ({len(app.editors.statuses.keys(status)):5d} scenes): "
                  f"{_figures(ms)}")
    finally:
        probe.close()
        app.stop()
        shutil.rmtree(folder, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edits", type=int, default=30)
    parser.add_argument("--scenes", type=int, default=10_000)
    args = parser.parse_args()
    print(describe())
    bench_edits(args.edits)
    bench_filter(args.scenes)


if __name__ == "__main__":
    main()
