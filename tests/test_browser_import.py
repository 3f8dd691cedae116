"""Browser: a VMRD folder imported with ``stacklens import vmrd`` opens in the app with its 2D
boxes, relations and order on the image, and the panel explains that there is no depth."""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest

from annotator.formats import export_vmrd
from scene_factory import make_box_scene
from test_browser import (CHROMIUM, CHROMIUM_ARGS, REPO, STACKLENS, _dismiss_webgl_notice,
                          _free_port, _read_url, start_serve, stop_serve)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                       reason="needs Debian's /usr/bin/chromium"),
]


def test_imported_vmrd_scene_in_chromium(tmp_path: Path):
    sync_api = pytest.importorskip("playwright.sync_api")
    make_box_scene(tmp_path / "native", n_objects=5, scene_id="00042")
    export_vmrd(tmp_path / "native", tmp_path / "VMRD")
    scenes = tmp_path / "scenes"
    done = subprocess.run([str(STACKLENS), "import", "vmrd", str(tmp_path / "VMRD"), "--out",
                           str(scenes)], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    proc = start_serve(scenes, "--port", str(_free_port()))
    shot = Path(os.environ.get("STACKLENS_IMPORT_SCREENSHOT", tmp_path / "vmrd.png"))
    try:
        url = _read_url(proc, timeout=30)
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(url)
                page.get_by_text("source: vmrd").first.wait_for(timeout=30_000)
                page.get_by_text("No depth:").first.wait_for(timeout=10_000)
                _dismiss_webgl_notice(page)
                time.sleep(1.5)
                page.screenshot(path=str(shot))
                body = page.locator("body").inner_text()
                assert "RGB only" in body and "Manipulation order:" in body
                assert "Cannot show scene" not in body and "Traceback" not in body
            finally:
                browser.close()
    finally:
        stop_serve(proc)
