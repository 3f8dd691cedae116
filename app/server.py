"""The StackLens viser app: one ViserServer, one scene Store, one ClientSession per browser tab."""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import viser

from annotator import Store

from .scene_cache import SceneCache
from .session import ClientSession

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


class StackLensApp:
    """Serves a folder of scenes. Shared by all tabs: the Store and the render cache; per tab:
    a ClientSession (scene shown, layer toggles, camera)."""

    def __init__(self, scenes: Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 verbose: bool = False) -> None:
        self.store = Store(scenes)  # FormatError when the folder does not exist
        self.cache = SceneCache(self.store)
        self._sessions: dict[int, ClientSession] = {}
        self._lock = threading.Lock()
        self.server = viser.ViserServer(host=host, port=port, label="StackLens", verbose=verbose)
        self.server.gui.configure_theme(control_width="large", show_share_button=False,
                                        brand_color=(40, 110, 190))
        self.server.gui.main_panel.dock_right()  # the 3D view is not hidden under the panel
        self.server.scene.set_up_direction("+z")
        self._set_initial_camera()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    @property
    def host(self) -> str:
        return self.server.get_host()

    @property
    def port(self) -> int:
        """The port actually bound (viser moves on to the next free port when it is taken)."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def sessions(self) -> dict[int, ClientSession]:
        """The open browser tabs by viser client id."""
        with self._lock:
            return dict(self._sessions)

    def wait_for_session(self, timeout: float = 10.0, newer_than: int = -1) -> ClientSession:
        """The first tab with a client id above ``newer_than`` once it shows its first scene
        (for tests and benchmarks: pass the largest id seen before connecting)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for client_id, session in sorted(self.sessions().items()):
                if client_id > newer_than and session.started.is_set():
                    return session
            time.sleep(0.01)
        raise TimeoutError(f"no new browser tab within {timeout} s")

    def newest_client_id(self) -> int:
        """The largest client id of the open tabs (-1 when none)."""
        return max(self.sessions(), default=-1)

    def stop(self) -> None:
        self.server.stop()
        self.cache.close()

    def _on_connect(self, client: viser.ClientHandle) -> None:
        try:
            session = ClientSession(client, self.store, self.cache)
        except Exception as exc:  # e.g. the scene folder vanished: say so, keep serving
            log.exception("cannot open a tab for client %s", client.client_id)
            client.add_notification("StackLens cannot open this tab", str(exc), color="red")
            return
        with self._lock:
            self._sessions[client.client_id] = session
        session.start()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self._sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def _set_initial_camera(self) -> None:
        """Frame the first scene for every new tab (before the tab reports its own camera)."""
        keys = self.store.keys()
        if not keys:
            return
        try:
            framing = self.cache.get(keys[0]).framing
        except Exception:  # a bad first scene is reported when a tab opens it
            return
        camera = self.server.initial_camera
        camera.up = framing.up
        camera.position = framing.position
        camera.look_at = framing.look_at


def serve(scenes: Path | None = None, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
          block: bool = True) -> StackLensApp:
    """Start StackLens on ``scenes`` (default: the bundled sample scenes) and print its URL.
    With ``block`` it serves until interrupted (Ctrl+C); otherwise it returns the running app."""
    if scenes is None:
        import sample_scenes

        scenes = sample_scenes.path()
    app = StackLensApp(Path(scenes), host=host, port=port)
    print(f"StackLens is serving {len(app.store.keys())} scene(s) from {app.store.root}")
    print(f"Open {app.url}", flush=True)
    if not block:
        return app
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return app

