"""End to end: ``stacklens serve`` on a sample scene, headless Chromium clicks Robot, then Play,
and sees the first pick's outcome appear.

Set ``STACKLENS_ROBOT_SCREENSHOT=docs/robot.png`` (and ``STACKLENS_ROBOT_REPLAN_SCREENSHOT=…``
for the re-planned order) to also write the README screenshots.
"""
from __future__ import annotations

import os
import re
import shutil
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from test_browser import CHROMIUM, CHROMIUM_ARGS, _dismiss_webgl_notice, server_url  # noqa: F401

REPO = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                       reason="needs Debian's /usr/bin/chromium"),
]


@pytest.fixture
def scenes(tmp_path: Path) -> Path:
    root = tmp_path / "scenes"
    root.mkdir()
    shutil.copytree(REPO / "sample_scenes" / "val-s1-00006", root / "val-s1-00006")
    return root


@contextmanager
def _robot_tab(server_url: str):
    """Chromium on the served sample scene, with the Robot tab open."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(server_url)
            # the name is also in hidden copies (a closed dropdown): wait for one that shows,
            # and long, as a loaded machine draws the first frame in software late
            page.get_by_text("val-s1-00006").filter(visible=True).first.wait_for(timeout=90_000)
            _dismiss_webgl_notice(page)
            # DOM clicks: software WebGL keeps the page too busy for Playwright's actionability wait
            page.get_by_role("tab", name="Robot").click(force=True)
            yield page
        finally:
            browser.close()


def _choose(page, dropdown: str, option: str) -> None:
    """Pick ``option`` in the Robot tab's ``dropdown`` as a person would."""
    page.get_by_role("combobox", name=dropdown).click(timeout=90_000)
    page.get_by_role("option", name=option).click(timeout=90_000)


def _keep_screenshot(shot: Path, env: str) -> None:
    """Copy ``shot`` to the path in the environment variable ``env``, when it is set."""
    target = os.environ.get(env)
    if target:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, target)


def test_robot_tab_plays_in_chromium(server_url: str, tmp_path: Path):  # noqa: F811
    shot = tmp_path / "robot.png"
    with _robot_tab(server_url) as page:
        page.get_by_role("button", name="▶ Play").click(force=True)
        # the first pick's outcome line ("1. safe · bottle #3: removed; …")
        page.get_by_text("bottle #3: removed").wait_for(timeout=120_000)
        # the running summary; Playwright may see the outcome line late (software WebGL keeps
        # the page busy), by when later picks can have moved the count on
        page.get_by_text(re.compile(r"removed [1-5]/5")).wait_for(timeout=10_000)
        time.sleep(1.5)
        page.screenshot(path=str(shot))
        body = page.locator("body").inner_text()
        assert "Traceback" not in body
    image = np.asarray(Image.open(shot).convert("RGB"))
    viewport = image[100:700, 400:850].reshape(-1, 3)
    assert len(np.unique(viewport // 16, axis=0)) > 20  # a drawn scene, not a blank canvas
    _keep_screenshot(shot, "STACKLENS_ROBOT_SCREENSHOT")


def test_robot_tab_replans_in_chromium(server_url: str, tmp_path: Path):  # noqa: F811
    """Order "Model, re-planned after each pick", then Play: the first pick's line says what
    the bundled models found when they looked at the table."""
    with _robot_tab(server_url) as page:
        _choose(page, "Order", "Model, re-planned after each pick")
        page.get_by_role("button", name="▶ Play").click(force=True)
        line = page.get_by_text("looked again:").first
        line.wait_for(timeout=180_000)
        assert "on the table" in line.inner_text()
        time.sleep(1.0)
        page.screenshot(path=str(tmp_path / "robot-replan.png"))
        assert "Traceback" not in page.locator("body").inner_text()
    _keep_screenshot(tmp_path / "robot-replan.png", "STACKLENS_ROBOT_REPLAN_SCREENSHOT")


def test_robot_tab_plays_the_grasp_networks_grasps_in_chromium(server_url: str,  # noqa: F811
                                                               tmp_path: Path):
    """Grasps "Grasp networks (GR-ConvNet + GG-CNN)", then Play: the bundled networks' grasps
    are predicted for the scene and the first pick goes through."""
    with _robot_tab(server_url) as page:
        _choose(page, "Grasps", "Grasp networks (GR-ConvNet + GG-CNN)")
        page.get_by_role("button", name="▶ Play").click(force=True)
        page.get_by_text("bottle #3: removed").wait_for(timeout=180_000)
        time.sleep(1.0)
        page.screenshot(path=str(tmp_path / "robot-networks.png"))
        assert "Traceback" not in page.locator("body").inner_text()
    _keep_screenshot(tmp_path / "robot-networks.png", "STACKLENS_ROBOT_NETWORKS_SCREENSHOT")
