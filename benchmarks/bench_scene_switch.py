"""Scene-switch latency of the StackLens scene view (target: under 0.5 s for 640×480 scenes).

Measures, for every scene, the time from a switch request (what a dropdown choice or a
previous/next click calls) until a headless websocket client (app.probe) has *received* every
message of the switch: point cloud, frustum with image, boxes, labels, arrows, panel images and
texts. A marker GUI element queued right after the switch arrives last (one ordered stream per
tab), so its arrival time is the switch's end. Browser-side WebGL drawing is not included.

Three cases:
  cold  render cache emptied before each switch (a jump to a scene never opened)
  next  previous/next browsing as a user does it (0.5 s between clicks, neighbours prefetched)
  warm  every scene already cached (going back to a scene)

With --browser it also drives headless Chromium (software WebGL here) through Playwright:
"Next" clicks until the new scene's info card is on the page and the next frame is drawn.

    .venv/bin/python benchmarks/bench_scene_switch.py [--scenes DIR] [--rounds N] [--browser]

Without --scenes it uses the bundled sample scenes, or, when there are none yet, 8 analytic
640×480 scenes from tests/scene_factory.py written to a temporary folder.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import viser  # noqa: E402

from annotator import FormatError, Store  # noqa: E402
from app.probe import ViserProbe  # noqa: E402
from app.server import StackLensApp  # noqa: E402
from app.session import ClientSession  # noqa: E402


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, viser {viser.__version__}")


def default_scenes() -> Path:
    try:
        import sample_scenes

        folder = sample_scenes.path()
        if Store(folder).keys():
            return folder
    except Exception:
        pass
    sys.path.insert(0, str(ROOT / "tests"))
    from scene_factory import make_box_scene

    folder = Path(tempfile.mkdtemp(prefix="stacklens-bench-"))
    for k, n in enumerate((3, 4, 5, 6, 7, 8, 4, 5)):
        make_box_scene(folder, n_objects=n, scene_id=f"factory-{k:02d}-{n}obj")
    return folder


class SwitchTimer:
    """Times switches of one tab until the probe has received all of their messages."""

    def __init__(self, session: ClientSession, probe: ViserProbe) -> None:
        self.session = session
        self.probe = probe

    def switch(self, key: str) -> tuple[float, float]:
        """(seconds until the switch was queued, seconds until it was received)."""
        t0 = time.perf_counter()
        ok = self.session.show(key)
        queued = time.perf_counter() - t0
        arrived = self.probe.sync(self.session.client)  # queued after the switch: arrives last
        if not ok:
            raise RuntimeError(f"scene {key} could not be shown: {self.session.last_error}")
        return queued, arrived.time - t0


def summarise(name: str, queued: list[float], received: list[float]) -> None:
    print(f"  {name:5s}  n={len(received):3d}   received mean {statistics.mean(received) * 1e3:6.1f} ms"
          f"   max {max(received) * 1e3:6.1f} ms   (queued mean "
          f"{statistics.mean(queued) * 1e3:6.1f} ms, max {max(queued) * 1e3:6.1f} ms)")


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
FRAME = "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))"


def browser_switches(app: StackLensApp, keys: list[str], rounds: int) -> list[float]:
    """Seconds from a "Next" click in Chromium until the next scene is on screen (cold cache)."""
    from playwright.sync_api import sync_playwright

    times = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(app.url)
            page.get_by_text("Next ▶").wait_for(timeout=60_000)
            page.locator(f"code:text-is('{keys[0]}')").first.wait_for(timeout=60_000)
            time.sleep(5)  # first draw, shader compilation
            current = 0
            for _ in range(rounds * len(keys)):
                current = (current + 1) % len(keys)
                app.cache.wait_idle()
                app.cache.clear()
                t0 = time.perf_counter()
                page.get_by_text("Next ▶").dispatch_event("click")
                page.locator(f"code:text-is('{keys[current]}')").first.wait_for(timeout=30_000)
                page.evaluate(FRAME)
                times.append(time.perf_counter() - t0)
                time.sleep(1.0)
        finally:
            browser.close()
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=Path, default=None)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--browser", action="store_true",
                        help="also time Next clicks in headless Chromium (/usr/bin/chromium)")
    args = parser.parse_args()
    folder = args.scenes or default_scenes()
    generated = args.scenes is None and folder.name.startswith("stacklens-bench-")

    app = StackLensApp(folder, port=0)
    probe = ViserProbe(app.url)
    try:
        session = app.wait_for_session(timeout=30)
        keys, sizes, skipped = [], set(), []
        for key in app.store.keys():
            try:
                camera = app.store.load(key)[0].camera
            except FormatError:
                skipped.append(key)
                continue
            keys.append(key)
            sizes.add((camera.width, camera.height))
        timer = SwitchTimer(session, probe)
        print(f"machine: {machine()}")
        print(f"scenes:  {len(keys)} from {folder} (sizes {sorted(sizes)})"
              + (f"; skipped unreadable: {', '.join(skipped)}" if skipped else ""))
        timer.switch(keys[-1])  # warm up the connection and code paths

        cold_q, cold_r = [], []
        for _ in range(args.rounds):
            for key in keys:
                app.cache.wait_idle()  # no background work overlaps
                app.cache.clear()
                q, r = timer.switch(key)
                cold_q.append(q)
                cold_r.append(r)

        next_q, next_r = [], []
        app.cache.clear()
        app.cache.wait_idle()  # no background work overlaps
        timer.switch(keys[0])
        for _ in range(args.rounds):
            for _key in keys:
                time.sleep(0.5)  # a user's pause between clicks: the neighbour is prefetched
                nxt = keys[(keys.index(session.current_key) + 1) % len(keys)]
                q, r = timer.switch(nxt)
                next_q.append(q)
                next_r.append(r)

        warm_q, warm_r = [], []
        app.cache.wait_idle()  # no background work overlaps
        for key in keys:
            app.cache.get(key)
        for _ in range(args.rounds):
            for key in keys:
                q, r = timer.switch(key)
                warm_q.append(q)
                warm_r.append(r)

        print("scene switch, request → all messages received by the client:")
        summarise("cold", cold_q, cold_r)
        summarise("next", next_q, next_r)
        summarise("warm", warm_q, warm_r)
        worst = max(cold_r + next_r + warm_r)
        print(f"worst case {worst * 1e3:.1f} ms — target 500 ms: {'met' if worst < 0.5 else 'MISSED'}")
        if args.browser:
            shown = browser_switches(app, keys, args.rounds)
            print("browser (headless Chromium), Next click → new scene drawn, cold cache:")
            print(f"  n={len(shown)}   mean {statistics.mean(shown) * 1e3:6.1f} ms   "
                  f"median {statistics.median(shown) * 1e3:6.1f} ms   max {max(shown) * 1e3:6.1f} ms")
    finally:
        probe.close()
        app.stop()
        if generated:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
