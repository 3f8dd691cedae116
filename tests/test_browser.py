"""End to end: ``python -m app serve`` in a subprocess, driven by headless Debian Chromium.

Set ``STACKLENS_SCREENSHOT=docs/screenshot.png`` to also write the README screenshot.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from scene_factory import make_box_scene

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
REPO = Path(__file__).resolve().parents[1]
# The installed console command, as a user runs it (next to this interpreter in the venv).
STACKLENS = Path(sys.executable).with_name("stacklens")

pytestmark = [
    pytest.mark.browser,
    # CI installs chromium (scripts/setup.sh --dev), so there a missing browser is a failure.
    pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                       reason="needs Debian's /usr/bin/chromium"),
]


@pytest.fixture
def scenes(tmp_path: Path) -> Path:
    root = tmp_path / "scenes"
    make_box_scene(root, n_objects=5, scene_id="stack-of-four")
    make_box_scene(root, n_objects=3, scene_id="stack-of-two")
    broken = make_box_scene(root, n_objects=3, scene_id="zz-broken")
    (broken / "labels.json").write_text('{"schema": "stacklens.labels/1", "objects": [')
    return root


@contextlib.contextmanager
def serving(scenes: Path, *options: str, port: int | None = None, timeout: float = 30):
    """Run ``stacklens serve --scenes SCENES [OPTIONS]`` as a user does; yields the URL it
    prints and stops it with Ctrl+C (SIGINT) afterwards."""
    proc = start_serve(scenes, *options, "--port", str(port or _free_port()))
    try:
        yield _read_url(proc, timeout=timeout)
    finally:
        stop_serve(proc)


def start_serve(scenes: Path, *options: str) -> subprocess.Popen:
    """``stacklens serve --scenes SCENES [OPTIONS]`` in a subprocess, its output on a pipe."""
    return subprocess.Popen(
        [str(STACKLENS), "serve", "--scenes", str(scenes), *options],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        # Ctrl+C as in a terminal: a test run started in the background (``pytest &``, some
        # CI runners) passes SIGINT on ignored, and the server would only stop when killed
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def stop_serve(proc: subprocess.Popen) -> None:
    """Ctrl+C (serve() stops viser cleanly on it); killed if it has not stopped in 10 s."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture
def server_url(scenes: Path):
    """``stacklens serve`` on the test scenes; the URL it prints."""
    with serving(scenes) as url:
        yield url


def test_scene_view_in_chromium(server_url: str, tmp_path: Path):
    sync_api = pytest.importorskip("playwright.sync_api")
    shot = tmp_path / "stacklens.png"
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(server_url)
            # The scene browser and the first scene's info card.
            page.get_by_text("Next ▶").wait_for(timeout=30_000)
            # other tabs' hidden panels name the scene too: wait for a visible mention
            page.get_by_text("stack-of-four").filter(visible=True).first.wait_for(timeout=30_000)
            page.get_by_text("Manipulation order:").wait_for(timeout=30_000)
            _dismiss_webgl_notice(page)
            time.sleep(2.5)  # let software WebGL draw the point cloud
            page.screenshot(path=str(shot))

            # Previous wraps to the broken scene: a notification, no traceback.
            page.get_by_text("◀ Previous").click()
            page.get_by_text("Cannot show scene").first.wait_for(timeout=10_000)
            body = page.locator("body").inner_text()
            assert "labels.json" in body and "Traceback" not in body

            # Next wraps back around: the server kept serving.
            page.get_by_text("Next ▶").click()
            page.get_by_text("source: synthetic").filter(visible=True).first.wait_for(
                timeout=30_000)
            assert "stack-of-four" in page.locator("body").inner_text()
        finally:
            browser.close()

    image = np.asarray(Image.open(shot).convert("RGB"))
    assert image.shape == (800, 1280, 3)
    viewport = image[100:700, 400:850].reshape(-1, 3)  # between the docked panels
    assert len(np.unique(viewport // 16, axis=0)) > 20  # a drawn scene, not a blank canvas
    target = os.environ.get("STACKLENS_SCREENSHOT")
    if target:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, target)


def open_app(browser, url: str, ready: str, width: int = 1280, height: int = 800):
    """A new page on the app at ``url``, once ``ready`` is shown, with the software-WebGL
    notice closed (on a busy machine it may linger; it only covers a corner)."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    page.get_by_text(ready).wait_for(timeout=30_000)
    try:
        _dismiss_webgl_notice(page)
    except Exception:
        pass
    return page


def _dismiss_webgl_notice(page) -> None:
    """viser warns about software WebGL (expected headless); close it for a clean shot."""
    notice = page.locator("#webgl-software-rendering")
    try:
        notice.wait_for(timeout=8_000)
    except Exception:
        return  # no notice (hardware WebGL): nothing to close
    # A DOM click: software WebGL keeps the page too busy for Playwright's actionability wait.
    notice.locator(".mantine-Notification-closeButton").dispatch_event("click")
    try:
        notice.wait_for(state="detached", timeout=10_000)
    except Exception:  # a loaded machine may keep it a while longer: it only hides a corner
        pass


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_url(proc: subprocess.Popen, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        if line.startswith("Open http://"):
            return line.split()[1]
    raise AssertionError("stacklens serve did not print its URL:\n" + "".join(seen))
