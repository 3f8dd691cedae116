"""The Model and Evaluate tabs in headless Chromium, as a person uses them on bundled sample
scenes: open "Model", press "Run model", read "Predicted order:"; open "Evaluate", press
"Evaluate", pick the worst scene and see its diff against the labels; choose a wrong pair,
read what the default relation trees read for it, switch to GSAGED and see its heat map, and
fix the labels with one click.

Set ``STACKLENS_MODEL_SCREENSHOTS=docs`` to also write ``model.png``, ``evaluate.png``,
``diff.png``, ``reading.png``, ``heatmap.png`` and ``fix.png`` there.
"""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

import sample_scenes
from app.server import StackLensApp
from test_browser import CHROMIUM, CHROMIUM_ARGS, open_app

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                       reason="needs Debian's /usr/bin/chromium"),
]

SCENES = ("test-s2-00001", "test-s3-00002", "val-s1-00004")


@pytest.fixture
def app(tmp_path: Path):
    root = tmp_path / "scenes"
    for key in SCENES:  # copies: the app may write its index and history beside the scenes
        shutil.copytree(sample_scenes.path() / key, root / key)
    stacklens = StackLensApp(root, port=0)
    yield stacklens
    stacklens.stop()


def click(locator) -> None:
    """A person's click, with time to spare: software WebGL on a shared machine can keep the
    page busy for a while."""
    locator.click(timeout=90_000)


def _wait(condition, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def test_run_model_then_evaluate_in_chromium(app: StackLensApp, tmp_path: Path):
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = open_app(browser, app.url, "Next ▶")
            session = app.wait_for_session(timeout=30)

            click(page.get_by_role("tab", name="Model"))
            click(page.get_by_role("button", name="Run model"))
            page.get_by_text("Predicted order:").first.wait_for(timeout=60_000)
            page.get_by_text("Stages:").first.wait_for(timeout=10_000)
            body = page.locator("body").inner_text()
            assert "Predicted order: 1." in body and "Traceback" not in body
            # One numbering: the predicted order names each detection that matches a labelled
            # object by the labels' number, as the step list and the Annotate tab do.
            assert "Order, step by step (predicted · labelled;" in body
            result = session.model.result
            assert result is not None and result.key == SCENES[0]
            matched = [o for o in result.objects if o.label is not None]
            assert matched and all(o.name == f"{o.category} #{o.label}" for o in matched)
            order_text = page.get_by_text("Predicted order:").first.inner_text()
            assert all(o.name in order_text for o in matched), order_text
            time.sleep(2.5)  # let software WebGL draw the prediction
            page.screenshot(path=str(tmp_path / "model.png"))

            click(page.get_by_role("tab", name="Evaluate"))
            click(page.get_by_role("button", name="Evaluate"))
            page.get_by_text(f"{len(SCENES)} scene(s) evaluated").wait_for(timeout=60_000)
            assert "| mAP | OR | OP | IA |" not in page.locator("body").inner_text()  # rendered
            page.get_by_text("IA by object count").first.wait_for(timeout=20_000)
            worst = session.evaluate.panel.scenes.options[1]
            click(page.get_by_role("combobox", name="Open scene"))
            click(page.get_by_role("option", name=worst))
            page.wait_for_timeout(500)
            page.screenshot(path=str(tmp_path / "evaluate.png"))
            click(page.get_by_role("tab", name="Model"))
            page.get_by_text("Against the labels:").first.wait_for(timeout=60_000)
            assert session.current_key == worst.split(" · ")[0]
            assert session.model.panel.mode.value == "Diff against the labels"
            time.sleep(2.5)
            page.screenshot(path=str(tmp_path / "diff.png"))
            assert "Traceback" not in page.locator("body").inner_text()

            # The wrong pair of the worst scene (listed first, named by its error): what the
            # default relation stage (the trees) read for it, then GSAGED's heat map of it.
            def choose_wrong_pair():
                _wait(lambda: session.assist.pairs)
                pairs = session.assist.pairs
                # a wrong pair of two detections that both match labelled objects can be fixed
                # alone ("Accept this edge"); otherwise the whole prediction is accepted
                fixable = {frozenset(p.detections) for p in session.model.result.diff.pairs
                           if p.kind != "correct" and None not in p.detections + p.objects}
                wrong = next((t for t, ab in pairs.items() if frozenset(ab) in fixable),
                             next((t for t in pairs if " — " in t), next(iter(pairs))))
                click(page.get_by_role("combobox", name="Pair", exact=True))
                click(page.get_by_role("option", name=wrong, exact=True))
                _wait(lambda: session.assist.panel.pair.value == wrong)
                return pairs, fixable, wrong

            choose_wrong_pair()
            click(page.get_by_role("button", name="Show heatmap"))
            text = page.get_by_text("what they read").first
            text.wait_for(timeout=120_000)
            assert session.assist.evidence is not None and session.assist.heatmap is None
            # the bundled trees read both objects' categories, and the reading names them
            page.get_by_text("categories read:").first.wait_for(timeout=30_000)
            text.evaluate("e => e.scrollIntoView({block: 'start'})")
            time.sleep(1.5)
            page.screenshot(path=str(tmp_path / "reading.png"))

            previous = session.model.result
            click(page.get_by_role("combobox", name="Relation head"))
            click(page.get_by_role("option", name="GSAGED (bundled)", exact=True))
            click(page.get_by_role("button", name="Run model"))
            _wait(lambda: session.model.result is not previous
                  and session.model.result.relations == "GSAGED (bundled)")
            pairs, fixable, wrong = choose_wrong_pair()
            click(page.get_by_role("button", name="Show heatmap"))
            text = page.get_by_text("what the head looked at").first
            text.wait_for(timeout=120_000)
            assert session.assist.heatmap is not None
            # the pair's text, its union box and the heat map below it, in view together
            text.evaluate("e => e.scrollIntoView({block: 'start'})")
            time.sleep(1.5)
            page.screenshot(path=str(tmp_path / "heatmap.png"))

            # One click fixes the labels: this edge when the pair is wrong, else the prediction.
            before = session.model.result.diff
            fix = "Accept this edge" if frozenset(pairs[wrong]) in fixable else "Accept prediction"
            session.assist.last_error = None
            click(page.get_by_role("button", name=fix))
            _wait(lambda: session.model.result.diff is not before or session.assist.last_error)
            assert session.model.result.diff is not before, (wrong, session.assist.last_error)
            page.get_by_text("Labels updated").first.wait_for(timeout=60_000)
            after = session.model.result.diff
            assert after.counts != before.counts or after.verdict != before.verdict
            page.get_by_text(after.verdict).first.wait_for(timeout=60_000)
            page.get_by_text("Against the labels:").first.evaluate(
                "e => e.scrollIntoView({block: 'start'})")
            time.sleep(2.5)
            page.screenshot(path=str(tmp_path / "fix.png"))
            assert "Traceback" not in page.locator("body").inner_text()
        finally:
            browser.close()
    target = os.environ.get("STACKLENS_MODEL_SCREENSHOTS")
    if target:
        Path(target).mkdir(parents=True, exist_ok=True)
        for name in ("model.png", "evaluate.png", "diff.png", "reading.png", "heatmap.png",
                     "fix.png"):
            shutil.copyfile(tmp_path / name, Path(target) / name)


def test_models_folder_offers_only_what_the_model_tab_runs_in_chromium(tmp_path: Path):
    """``serve --models DIR`` with a relation-trees checkpoint and a grasp network in DIR: the
    Relation head dropdown lists the trees, not the grasp network (which it once offered, and
    which then failed to load), and running the listed one shows an order.
    ``STACKLENS_MODEL_SCREENSHOTS=docs`` also writes ``models-folder.png`` there."""
    sync_api = pytest.importorskip("playwright.sync_api")
    from models.checkpoint import Checkpoint, save_checkpoint
    from models.grasp_nets import GraspNetConfig, build_grasp_net
    from models.loading import bundled

    root, extra = tmp_path / "scenes", tmp_path / "models"
    shutil.copytree(sample_scenes.path() / SCENES[0], root / SCENES[0])
    extra.mkdir()
    shutil.copy(bundled("trees"), extra / "my-trees.pt")
    config = GraspNetConfig(arch="ggcnn")
    save_checkpoint(extra / "grasp-net.pt", Checkpoint(
        "grasps", config.to_dict(), build_grasp_net(config).state_dict(), {}))
    app = StackLensApp(root, port=0, models=extra)
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = open_app(browser, app.url, "Next ▶")
                click(page.get_by_role("tab", name="Model"))
                click(page.get_by_role("combobox", name="Relation head"))
                page.get_by_role("option", name="my-trees.pt", exact=True).wait_for(timeout=30_000)
                options = page.get_by_role("option").all_inner_texts()
                assert "grasp-net.pt" not in options and "geometric" in options
                page.screenshot(path=str(tmp_path / "models-folder.png"))
                click(page.get_by_role("option", name="my-trees.pt", exact=True))
                click(page.get_by_role("button", name="Run model"))
                page.get_by_text("Predicted order:").first.wait_for(timeout=60_000)
                body = page.locator("body").inner_text()
                assert "my-trees.pt" in body and "Cannot load the model" not in body
                assert "Traceback" not in body
            finally:
                browser.close()
    finally:
        app.stop()
    target = os.environ.get("STACKLENS_MODEL_SCREENSHOTS")
    if target:
        shutil.copyfile(tmp_path / "models-folder.png", Path(target) / "models-folder.png")
