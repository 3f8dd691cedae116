"""Nobody else gets in: foreign websocket origins are refused, a non-loopback bind needs the
token, and no scene key from the browser leaves the scenes folder. Checked with raw websocket
clients against a real server, and on the pure policy."""
from __future__ import annotations

import http.client
import urllib.request
from pathlib import Path

import pytest
import viser
import websockets.exceptions
import websockets.sync.client

from app.access import AccessPolicy, is_loopback
from app.probe import ViserProbe
from app.server import StackLensApp
from scene_factory import make_box_scene

PROTOCOL = [f"viser-v{viser.__version__}"]


# -- the policy ------------------------------------------------------------------------------
def test_loopback_bind_accepts_its_own_origins_and_programs_only():
    p = AccessPolicy.for_bind("127.0.0.1", 8080)
    assert p.token is None
    for own in ("http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080"):
        assert p.websocket(own, "127.0.0.1:8080", "/", None).action == "pass", own
    assert p.websocket(None, "127.0.0.1:8080", "/", None).action == "pass"  # a program
    for foreign in ("http://evil.example", "http://evil.example:8080", "http://127.0.0.1:8081",
                    "http://localhost", "null", "file://", "http://127.0.0.1:8080.evil.example"):
        assert p.websocket(foreign, "127.0.0.1:8080", "/", None).action == "refuse", foreign
    # DNS rebinding: the page's origin is the attacker's name even when it resolves to us
    assert p.websocket("http://rebind.example:8080", "rebind.example:8080", "/",
                       None).action == "refuse"
    assert p.page("/", None).action == "pass"


def test_non_loopback_bind_needs_the_token_from_url_or_cookie():
    p = AccessPolicy.for_bind("0.0.0.0", 9000, token="s3cret")
    assert p.token == "s3cret" and AccessPolicy.for_bind("0.0.0.0", 9000).token  # generated
    assert p.url("0.0.0.0").endswith(":9000/?token=s3cret")
    cookie = f"{p.cookie_name}=s3cret"
    # the page: the token once in the URL → redirect that sets the cookie; then the cookie
    first = p.page("/?token=s3cret&darkMode", None)
    assert first.action == "redirect" and first.location == "/?darkMode"
    assert first.cookie.startswith(cookie) and "HttpOnly" in first.cookie
    assert "SameSite=Strict" in first.cookie
    assert p.page("/", cookie).action == "pass"
    assert p.page("/", None).action == "refuse"
    assert p.page("/?token=wrong", None).action == "refuse"
    assert p.page("/", f"{p.cookie_name}=wrong").action == "refuse"
    # the websocket: own origin (the host the browser used) and the token
    own = "http://labhost:9000"
    assert p.websocket(own, "labhost:9000", "/", cookie).action == "pass"
    assert p.websocket(own, "labhost:9000", "/", None).action == "refuse"
    assert p.websocket(None, "labhost:9000", "/?token=s3cret", None).action == "pass"
    assert p.websocket(None, "labhost:9000", "/", None).action == "refuse"  # programs too
    assert p.websocket("http://evil.example:9000", "labhost:9000", "/", cookie).action == "refuse"


def test_loopback_names():
    assert all(is_loopback(h) for h in ("127.0.0.1", "localhost", "::1", "[::1]", "127.0.0.2"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "192.168.1.5", "example.org", "::"))


# -- a real server ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("access")
    make_box_scene(root / "scenes", n_objects=3, scene_id="a-three")
    make_box_scene(root / "scenes", n_objects=4, scene_id="b-four")
    make_box_scene(root, n_objects=3, scene_id="outside")  # a scene next to the folder
    return root / "scenes"


@pytest.fixture(scope="module")
def app(scenes: Path):
    stacklens = StackLensApp(scenes, port=0)
    yield stacklens
    stacklens.stop()


def raw_connect(url: str, origin: str | None):
    return websockets.sync.client.connect(url.replace("http://", "ws://", 1), origin=origin,
                                          subprotocols=PROTOCOL, open_timeout=10)


def test_a_foreign_origin_gets_nothing(app: StackLensApp):
    before = app.newest_client_id()
    with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
        raw_connect(app.url, "http://evil.example")
    assert refused.value.response.status_code == 403
    assert b"not this app" in refused.value.response.body
    assert app.newest_client_id() == before  # no tab was opened for it


@pytest.mark.parametrize("alias", ["127.0.0.1", "localhost"])
def test_the_apps_own_origin_gets_the_scene(app: StackLensApp, alias: str):
    before = app.newest_client_id()
    probe = ViserProbe(app.url, origin=f"http://{alias}:{app.port}")
    try:
        session = app.wait_for_session(30, newer_than=before)
        assert session.current_key == "a-three"
        probe.wait_for(lambda m: m.type == "PointCloudMessage", timeout=30)
    finally:
        probe.close()


def test_a_program_without_origin_is_served_on_loopback(app: StackLensApp):
    before = app.newest_client_id()
    probe = ViserProbe(app.url)
    try:
        app.wait_for_session(30, newer_than=before)
    finally:
        probe.close()


def test_no_scene_key_from_the_browser_leaves_the_folder(app: StackLensApp, scenes: Path):
    before = app.newest_client_id()
    probe = ViserProbe(app.url)
    try:
        session = app.wait_for_session(30, newer_than=before)
        dropdown = probe.gui_uuid("GuiDropdownMessage", "Scene")
        for key in ("../outside", "../scenes/../outside", str(scenes.parent / "outside"), ".."):
            probe.send_gui_value(dropdown, key)
            probe.sync(session.client)
            assert session.current_key != "outside"
            assert session.show(key) is False
            assert "a scene folder name" in session.last_error or \
                "existing scene" in session.last_error
        assert session.show("b-four")  # and the tab keeps working
    finally:
        probe.close()


@pytest.mark.parametrize("path", ["/../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd",
                                  "/..%2f..%2fetc%2fpasswd", "/a-three/labels.json"])
def test_http_paths_cannot_reach_files_outside_the_client_bundle(app: StackLensApp, path: str):
    conn = http.client.HTTPConnection("127.0.0.1", app.port, timeout=10)
    conn.request("GET", path)
    response = conn.getresponse()
    assert response.status == 404 and b"root:" not in response.read()


def test_non_loopback_bind_requires_the_token(scenes: Path, capsys):
    app = StackLensApp(scenes, host="0.0.0.0", port=0, token="t0ken")
    try:
        local = f"http://127.0.0.1:{app.port}"
        assert app.url.endswith(f":{app.port}/?token=t0ken")
        # the page: without the token refused; with it, a redirect that sets the cookie
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(local + "/")
        assert refused.value.code == 403
        conn = http.client.HTTPConnection("127.0.0.1", app.port, timeout=10)
        conn.request("GET", "/?token=t0ken")
        first = conn.getresponse()
        assert first.status == 302 and first.getheader("Location") == "/"
        cookie = first.getheader("Set-Cookie").split(";")[0]
        first.read()
        conn.close()  # the websockets server answers one HTTP request per connection
        conn = http.client.HTTPConnection("127.0.0.1", app.port, timeout=10)
        conn.request("GET", "/", headers={"Cookie": cookie})
        page = conn.getresponse()
        assert page.status == 200 and b"<html" in page.read()[:200]
        # the websocket: refused without the token even from the app's own origin
        with pytest.raises(websockets.exceptions.InvalidStatus):
            raw_connect(local, f"http://127.0.0.1:{app.port}")
        before = app.newest_client_id()
        probe = ViserProbe(local, origin=f"http://127.0.0.1:{app.port}",
                           headers={"Cookie": cookie})  # as the browser does after the redirect
        try:
            app.wait_for_session(30, newer_than=before)
        finally:
            probe.close()
        before = app.newest_client_id()
        probe = ViserProbe(local + "/?token=t0ken")  # a program passes it on the URL
        try:
            app.wait_for_session(30, newer_than=before)
        finally:
            probe.close()
    finally:
        app.stop()


def test_serve_warns_and_prints_the_token_off_loopback(scenes: Path, capsys):
    from app.server import serve

    app = serve(scenes, host="0.0.0.0", port=0, block=False)
    try:
        out = capsys.readouterr()
        assert f"?token={app.access.token}" in out.out
        assert "not a loopback address" in out.err
    finally:
        app.stop()
