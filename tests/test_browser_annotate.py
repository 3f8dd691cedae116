"""The Annotate tab in headless Chromium: a person clicks the block, then the box it rests
on, and sees the arrow and the new manipulation order; Ctrl+Z undoes it.

Set ``STACKLENS_ANNOTATE_SCREENSHOT=docs/annotate.png`` to also write the README screenshot.
"""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from annotator import Relation, load_labels
from app.picking import project_viewer
from app.server import StackLensApp
from scene_factory import make_box_scene
from test_browser import CHROMIUM, CHROMIUM_ARGS, open_app

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                       reason="needs Debian's /usr/bin/chromium"),
]


@pytest.fixture
def app(tmp_path: Path):
    root = tmp_path / "scenes"
    make_box_scene(root, n_objects=4, scene_id="tower-and-block")
    stacklens = StackLensApp(root, port=0, user="browser-test")
    yield stacklens
    stacklens.stop()


def _screen_point(session, canvas_box: dict, world: np.ndarray) -> tuple[float, float]:
    cam = session.client.camera
    uv, front = project_viewer(world[None], np.asarray(cam.position), np.asarray(cam.wxyz),
                               cam.fov, cam.aspect)
    assert front[0]
    return (canvas_box["x"] + uv[0, 0] * canvas_box["width"],
            canvas_box["y"] + uv[0, 1] * canvas_box["height"])


def _top_of(session, obj_id: int) -> np.ndarray:
    box = next(o.box for o in session.annotate._view.objects if o.id == obj_id)
    return box.center + np.array([0.0, 0.0, 0.45 * box.extents[2]])


def test_relation_by_two_clicks_changes_the_order(app: StackLensApp, tmp_path: Path):
    sync_api = pytest.importorskip("playwright.sync_api")
    folder = app.store.scene_dir("tower-and-block")
    shot = tmp_path / "annotate.png"
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = open_app(browser, app.url, "Manipulation order:")
            session = app.wait_for_session(timeout=30)
            order_before = session.scenes.order.content
            assert order_before.index("block (#4)") > order_before.index("box (#1)")
            page.get_by_role("tab", name="Annotate").click()
            page.get_by_text("Click an object, then the object it rests on.").wait_for(
                timeout=10_000)
            time.sleep(2.0)  # let software WebGL draw the scene and its click targets
            canvas = page.locator("canvas").first.bounding_box()
            # click the block (#4), then the top box of the tower (#3)
            page.mouse.click(*_screen_point(session, canvas, _top_of(session, 4)))
            page.get_by_text("rests on … click the object below it").wait_for(timeout=10_000)
            page.mouse.click(*_screen_point(session, canvas, _top_of(session, 3)))
            page.get_by_text("block #4** rests on #3".replace("**", "")).first.wait_for(
                timeout=10_000)
            assert Relation(4, 3) in load_labels(folder).relations
            order_after = session.scenes.order.content
            assert order_after.startswith("**Manipulation order:** 1. block (#4)")
            time.sleep(1.5)
            page.screenshot(path=str(shot))
            # Ctrl+Z (a viser command hotkey) undoes it
            page.mouse.move(canvas["x"] + 30, canvas["y"] + 30)
            page.keyboard.press("Control+z")
            deadline = time.monotonic() + 10
            while Relation(4, 3) in load_labels(folder).relations and time.monotonic() < deadline:
                time.sleep(0.05)
            assert Relation(4, 3) not in load_labels(folder).relations
            assert "Traceback" not in page.locator("body").inner_text()
        finally:
            browser.close()
    target = os.environ.get("STACKLENS_ANNOTATE_SCREENSHOT")
    if target:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, target)


def test_suggest_keeps_the_relations_the_labeller_confirmed(app: StackLensApp, tmp_path: Path):
    """The labeller says box #1 rests on box #2 (the reverse of the tower); Suggest in
    Chromium adds the baseline's other relations, leaves its contradicting one out and says so,
    and labels.json keeps the labeller's relation."""
    from annotator import edits, save_labels

    sync_api = pytest.importorskip("playwright.sync_api")
    folder = app.store.scene_dir("tower-and-block")
    mine = edits.replace_relations(load_labels(folder), [(1, 2)], suggested=False)
    save_labels(folder, mine)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = open_app(browser, app.url, "Manipulation order:")
            page.get_by_role("tab", name="Annotate").click()
            page.get_by_text("Click an object, then the object it rests on.").wait_for(
                timeout=10_000)
            page.get_by_role("button", name="Suggest", exact=True).click()
            page.get_by_text("left out").wait_for(timeout=60_000)
            page.screenshot(path=str(tmp_path / "suggest.png"))
            labels = load_labels(folder)
            assert Relation(1, 2) in labels.relations  # the labeller's relation stays …
            assert not next(r for r in labels.relations if r == Relation(1, 2)).suggested
            assert Relation(2, 1) not in labels.relations  # … and its reverse is left out
            assert any(r.suggested for r in labels.relations)  # the others are suggested
            assert "Traceback" not in page.locator("body").inner_text()
        finally:
            browser.close()
