"""Access in a real browser (headless Debian Chromium): a page from another origin cannot open
the app's websocket; off loopback, the printed URL with its token opens the app once and the
cookie keeps it open, while the bare address is refused."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import viser

from app.server import StackLensApp
from scene_factory import make_box_scene
from test_browser import (CHROMIUM, CHROMIUM_ARGS, _free_port, _read_url, start_serve,
                          stop_serve)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists() and not os.environ.get("CI"),
                       reason="needs Debian's /usr/bin/chromium"),
]

PROBE_JS = """async ([url, protocol]) => await new Promise((done) => {
  const seen = {opened: false, messages: 0, closed: null};
  const ws = new WebSocket(url, [protocol]);
  ws.onopen = () => { seen.opened = true; };
  ws.onmessage = () => { seen.messages += 1; };
  ws.onclose = (e) => { seen.closed = e.code; done(seen); };
  setTimeout(() => done(seen), 8000);
})"""


@pytest.fixture
def scenes(tmp_path: Path) -> Path:
    root = tmp_path / "scenes"
    make_box_scene(root, n_objects=3, scene_id="stack-of-two")
    return root


def test_a_page_from_another_origin_gets_nothing(scenes: Path):
    sync_api = pytest.importorskip("playwright.sync_api")
    app = StackLensApp(scenes, port=0)
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page()
                page.route("http://evil.example/", lambda route: route.fulfill(
                    body="<html><body>a page from elsewhere</body></html>",
                    content_type="text/html"))
                page.goto("http://evil.example/")
                seen = page.evaluate(PROBE_JS, [f"ws://127.0.0.1:{app.port}",
                                                f"viser-v{viser.__version__}"])
                assert seen == {"opened": False, "messages": 0, "closed": 1006}
                assert app.sessions() == {}
            finally:
                browser.close()
    finally:
        app.stop()


def test_off_loopback_the_printed_url_opens_the_app_and_the_bare_address_does_not(
        scenes: Path, tmp_path: Path):
    sync_api = pytest.importorskip("playwright.sync_api")
    port = _free_port()
    proc = start_serve(scenes, "--host", "0.0.0.0", "--port", str(port))
    try:
        printed = _read_url(proc, timeout=60)
        assert "?token=" in printed
        url = f"http://127.0.0.1:{port}/?" + printed.split("?", 1)[1]
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                stranger = browser.new_page()
                response = stranger.goto(f"http://127.0.0.1:{port}/")
                assert response.status == 403
                assert "needs a token" in stranger.content()
                stranger.screenshot(path=str(tmp_path / "refused.png"))
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(url)
                assert "token" not in page.url  # the redirect took it out of the address bar
                page.get_by_text("Manipulation order:").wait_for(timeout=60_000)
                page.reload()  # remembered by the cookie
                page.get_by_text("Manipulation order:").wait_for(timeout=60_000)
                page.screenshot(path=str(tmp_path / "with-token.png"))
                if os.environ.get("STACKLENS_SCREENSHOT_DIR"):
                    out = Path(os.environ["STACKLENS_SCREENSHOT_DIR"])
                    for name in ("refused.png", "with-token.png"):
                        (out / name).write_bytes((tmp_path / name).read_bytes())
            finally:
                browser.close()
    finally:
        stop_serve(proc)
