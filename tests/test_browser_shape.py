"""End to end in Chromium: open the "3D shape" folder, switch on the completed voxels and the
PCA axes of a generated scene, see the per-object notes and the drawn voxels.

Set ``STACKLENS_SHAPE_SCREENSHOT=docs/shape3d.png`` to also keep the screenshot.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from test_browser import CHROMIUM, CHROMIUM_ARGS, REPO, _dismiss_webgl_notice, serving

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                       reason="needs Debian's /usr/bin/chromium"),
]
SAMPLE = REPO / "sample_scenes" / "test-s2-00003"


@pytest.fixture
def server_url(tmp_path: Path):
    root = tmp_path / "scenes"
    shutil.copytree(SAMPLE, root / "sample")
    labels = json.loads((root / "sample" / "labels.json").read_text())
    labels["objects"] = labels["objects"][:3]  # fewer objects: a quicker test
    keep = {o["id"] for o in labels["objects"]}
    labels["relations"] = [r for r in labels["relations"] if {r["child"], r["parent"]} <= keep]
    (root / "sample" / "labels.json").write_text(json.dumps(labels))
    with serving(root, timeout=60) as url:
        yield url


def _shape_layers_screenshot(server_url: str, shot: Path, *layers: str,
                             then: tuple[str, Path] | None = None) -> str:
    """Open the "3D shape" folder, switch on ``layers`` and the PCA axes, wait for the
    per-object notes, hide the point cloud and take a screenshot; ``then`` (layer, path):
    switch that layer on too and take a second one. The page's text."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(server_url)
            page.get_by_text("Manipulation order:").wait_for(timeout=60_000)
            _dismiss_webgl_notice(page)
            page.get_by_text("3D shape").first.click()
            for layer in (*layers, "PCA axes"):
                _tick(page, layer)
            # the notes arrive when the worker has computed the scene's 3D views
            page.wait_for_function("() => /lateral|ill-defined/.test(document.body.innerText)",
                                   timeout=240_000)
            # hide the cloud so the voxels stand out; only for the picture, so a page too busy
            # to take the click (seen twice, with a training job beside the tests) goes on
            try:
                _tick(page, "Points", ticked=False)
            except AssertionError:
                pass
            time.sleep(3)
            page.screenshot(path=str(shot))
            if then is not None:
                _tick(page, then[0])
                time.sleep(3)
                page.screenshot(path=str(then[1]))
            return page.locator("body").inner_text()
        finally:
            browser.close()


# Whether the checkbox of the visible label ``label`` is ticked (null: no such checkbox).
_TICKED_JS = """(label) => {
  const el = [...document.querySelectorAll('label, p, span, div')].find(
      e => e.children.length === 0 && e.textContent.trim() === label && e.offsetParent !== null);
  if (el && el.htmlFor && document.getElementById(el.htmlFor))
    return document.getElementById(el.htmlFor).checked;
  let row = el;
  while (row && !row.querySelector('input[type=checkbox]')) row = row.parentElement;
  return row ? row.querySelector('input[type=checkbox]').checked : null;
}"""


def _tick(page, label: str, ticked: bool = True) -> None:
    """Click a layer's checkbox label until its box shows ``ticked``: a click that lands while
    the panel is still being laid out can be lost, or wait on an element drawn over it. On a
    loaded machine the page (drawing the voxels in software) handles a click late; each click
    gets a long wait so that a late click is not taken for a lost one (a second would undo it)."""
    want = "true" if ticked else "false"
    for attempt in range(3):
        if page.evaluate(_TICKED_JS, label) is ticked:
            return
        target = page.get_by_text(label, exact=True).filter(visible=True).first
        try:
            target.click(timeout=10_000, force=attempt > 0)
            page.wait_for_function(f"() => ({_TICKED_JS})({json.dumps(label)}) === {want}",
                                   timeout=45_000)
            return
        except Exception:  # playwright's TimeoutError: try again
            continue
    raise AssertionError(f"the {label!r} checkbox did not become {'ticked' if ticked else 'unticked'}")


def _check_voxels_drawn(shot: Path, keep_as: str) -> None:
    image = np.asarray(Image.open(shot).convert("RGB"))
    viewport = image[100:700, 400:850].reshape(-1, 3)
    assert len(np.unique(viewport // 16, axis=0)) > 10
    target = os.environ.get(keep_as)
    if target:
        shutil.copyfile(shot, target)


def test_completed_voxels_and_axes_in_chromium(server_url: str, tmp_path: Path):
    shot = tmp_path / "shape.png"
    from models.loading import bundled
    from models.shape_stage import load_shape_net, reads_seen_free

    # the default source is the prediction: the bundled completion, which reads the voxels
    # the camera saw through and so needs the scene's depth image from the app
    assert reads_seen_free(load_shape_net(bundled("completion"), "completion")[0])
    body = _shape_layers_screenshot(server_url, shot, "Completed voxels")
    assert "Traceback" not in body and "needs the scene's depth image" not in body
    assert "wrist" in body or "ill-defined" in body
    _check_voxels_drawn(shot, "STACKLENS_SHAPE_SCREENSHOT")


def test_predicted_grasp_areas_in_chromium(server_url: str, tmp_path: Path):
    """Switch on the completed voxels, the grasp areas (bundled areas net on the completed
    shapes) and the PCA axes: the green contact voxels show on the completed shapes.
    ``STACKLENS_AREAS_SCREENSHOT=docs/areas.png`` keeps the screenshot."""
    before, shot = tmp_path / "completed.png", tmp_path / "areas.png"
    body = _shape_layers_screenshot(server_url, before, "Completed voxels",
                                    then=("Grasp areas", shot))
    assert "Traceback" not in body and "no grasp area predicted" not in body
    _check_voxels_drawn(shot, "STACKLENS_AREAS_SCREENSHOT")

    def green(path: Path) -> np.ndarray:  # the areas' ramp; the completed one is yellow to red
        rgb = np.asarray(Image.open(path).convert("RGB"))[100:700, 325:890].astype(int)
        return (rgb[..., 1] > rgb[..., 0] + 40) & (rgb[..., 1] > rgb[..., 2] + 40)

    assert (green(shot) & ~green(before)).sum() > 100  # the areas show on the completed shapes


def test_grasp_rectangles_and_grippers_in_chromium(server_url: str, tmp_path: Path):
    """Switch on the grippers and the grasp-rectangle image; the predicted top grasps appear,
    each with what the hand fit made of it. ``STACKLENS_GRASP_SCREENSHOT=docs/graspview.png``
    keeps the screenshot."""
    sync_api = pytest.importorskip("playwright.sync_api")
    shot = tmp_path / "grasps.png"
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(server_url)
            page.get_by_text("Manipulation order:").wait_for(timeout=60_000)
            _dismiss_webgl_notice(page)
            page.get_by_text("3D shape").first.click()
            _tick(page, "Gripper at top grasps")
            _tick(page, "Grasp rectangles (image)")
            page.wait_for_function("() => /top grasp q/.test(document.body.innerText)",
                                   timeout=240_000)
            image_label = page.get_by_text("Grasp rectangles (thick sides").filter(visible=True)
            image_label.first.wait_for(timeout=120_000)
            image_label.first.scroll_into_view_if_needed()
            time.sleep(3)
            page.screenshot(path=str(shot))
            body = page.locator("body").inner_text()
            assert "Traceback" not in body and "cannot compute grasps" not in body
            # each top grasp says whether the open hand fits around its object
            assert "fitted to the hand: turned" in body or "the hand does not fit" in body
        finally:
            browser.close()
    target = os.environ.get("STACKLENS_GRASP_SCREENSHOT")
    if target:
        shutil.copyfile(shot, target)
