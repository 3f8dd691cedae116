"""A headless viser client for tests and benchmarks: connects over the websocket like a browser
tab (so the app opens a real ClientSession for it) and records every message it receives.

It renders nothing; it tells *when* the server's messages arrived and *what* they were, which
is what a scene-switch benchmark and a "was the user notified?" test need.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import msgspec.msgpack
import viser
import websockets.sync.client
import zstandard


@dataclass(frozen=True)
class Received:
    time: float  # time.perf_counter() on arrival
    type: str  # viser message class name, e.g. "PointCloudMessage"
    fields: dict  # the message's fields (binary arrays left as placeholders)


class ViserProbe:
    def __init__(self, url: str, origin: str | None = None,
                 headers: dict[str, str] | None = None) -> None:
        """``url`` as printed by the app (a ``?token=…`` travels on the websocket URL);
        ``origin``: the Origin header a browser would send (none by default, as a program)."""
        ws_url = url.replace("http://", "ws://", 1)
        self._ws = websockets.sync.client.connect(
            ws_url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
            compression=None, open_timeout=10, origin=origin, additional_headers=headers)
        self._messages: list[Received] = []
        self._cond = threading.Condition()
        self._closed = False
        self._markers = 0
        self._thread = threading.Thread(target=self._read, name="viser-probe", daemon=True)
        self._thread.start()
        # viser registers a client (and runs on_client_connect) on its first camera report.
        self.send_camera(position=(1.0, -1.0, 1.0), look_at=(0.0, 0.0, 0.0))

    def send_camera(self, position: tuple[float, float, float],
                    look_at: tuple[float, float, float], fov: float = 0.9,
                    size: tuple[int, int] = (1280, 800)) -> None:
        """Report a viewer camera, as a browser does on connect and on every orbit."""
        import numpy as np
        import viser.transforms as vtf

        eye, target = np.asarray(position, float), np.asarray(look_at, float)
        forward = (target - eye) / np.linalg.norm(target - eye)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        wxyz = vtf.SO3.from_matrix(np.stack([right, down, forward], axis=1)).wxyz
        self._ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [float(v) for v in wxyz],
            "position": list(map(float, eye)), "fov": fov, "near": 0.01, "far": 1000.0,
            "image_height": size[1], "image_width": size[0],
            "look_at": list(map(float, target)), "up_direction": [0.0, 0.0, 1.0]}))

    def messages(self) -> list[Received]:
        with self._cond:
            return list(self._messages)

    def wait_for(self, match: Callable[[Received], bool], timeout: float = 10.0,
                 start: int = 0) -> Received:
        """The first message at index ≥ ``start`` satisfying ``match`` (waits for it)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for m in self._messages[start:]:
                    if match(m):
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    raise TimeoutError("no matching viser message arrived")
                self._cond.wait(left)

    def sync(self, client: viser.ClientHandle, timeout: float = 10.0) -> Received:
        """Wait until everything queued so far for ``client`` (this probe's handle on the
        server) has arrived: a marker element queued now arrives after all of it, since a tab's
        messages travel in order. Returns the marker's message (its ``time`` is the arrival)."""
        self._markers += 1
        token = f"probe-sync-{id(self)}-{self._markers}"
        start = len(self.messages())
        marker = client.gui.add_markdown(token, visible=False)
        client.flush()
        try:
            return self.wait_for(lambda m: token in (m.fields.get("props", {}).get("_markdown"),
                                                     m.fields.get("updates", {}).get("_markdown")),
                                 timeout=timeout, start=start)
        finally:
            marker.remove()

    def gui_uuid(self, message_type: str, label: str) -> str:
        """The id of a GUI element the server created, e.g. ("GuiDropdownMessage", "Scene")."""
        m = self.wait_for(lambda m: m.type == message_type
                          and m.fields.get("props", {}).get("label") == label)
        return m.fields["uuid"]

    def send_gui_value(self, uuid: str, value: object) -> None:
        """Change a GUI input as a user would (a button group reports the option clicked)."""
        self._ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid,
                                              "updates": {"value": value}}))

    def close(self) -> None:
        self._ws.close()
        self._thread.join(timeout=5)

    def _read(self) -> None:
        zstd = zstandard.ZstdDecompressor()
        try:
            for frame in self._ws:
                now = time.perf_counter()
                assert isinstance(frame, bytes)
                size = int.from_bytes(frame[0:8], "little")
                n = int.from_bytes(frame[8:16], "little")
                inner = msgspec.msgpack.decode(zstd.decompress(frame[16:16 + n],
                                                               max_output_size=size))
                batch = [Received(now, m.get("type", "?"), m) for m in inner["messages"]]
                with self._cond:
                    self._messages.extend(batch)
                    self._cond.notify_all()
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            with self._cond:
                self._closed = True
                self._cond.notify_all()
