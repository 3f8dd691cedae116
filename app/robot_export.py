"""A finished arm run as a ``.viser`` recording: open it with viser's static player in any
browser, no Python needed.

viser's scene serializer records what a server sends, so the run is replayed into a private
server (bound to 127.0.0.1 on a free port, no client ever connects) while the serializer
listens, with the simulated time between frames inserted as sleeps.
"""
from __future__ import annotations

from collections.abc import Sequence

import viser

from sim.arm import ArmFrame, ArmRun

from .robot_view import RobotView

RECORDING_FPS = 30.0  # frames kept in a .viser file per simulated second


def viser_recording(run: ArmRun, frames: Sequence[ArmFrame], fps: float = RECORDING_FPS
                    ) -> bytes:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        server.scene.set_up_direction("+z")
        view = RobotView(server, run)
        if frames:
            view.show(frames[0])
        serializer = server.get_scene_serializer()
        last = frames[0].t if frames else 0.0
        for frame in frames[1:]:
            if frame.t - last < 1.0 / fps and not frame.done:
                continue
            serializer.insert_sleep(frame.t - last)
            view.show(frame)
            last = frame.t
        return serializer.serialize()
    finally:
        server.stop()
