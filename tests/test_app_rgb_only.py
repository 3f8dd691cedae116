"""RGB-only scenes (imported from VMRD) in the app: the 2D boxes and relations are shown, the
3D layers are empty, and the panel says why — no error, no crash."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annotator import Store
from annotator.formats import import_vmrd
from app.image_views import placeholder_image
from app.probe import ViserProbe
from app.scene_view import NO_DEPTH_IMAGE_TEXT, build_scene_view
from app.server import StackLensApp
from scene_factory import make_box_scene
from test_formats_vmrd import _annotation, _object, write_vmrd


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("rgb-only")
    src = write_vmrd(tmp / "VMRD", {"00001": _annotation(
        _object("box", 1, (1, 1, 60, 40), children=(2,)),
        _object("pen", 2, (10, 10, 30, 14)))})
    out = tmp / "scenes"
    assert import_vmrd(src, out).written == ["00001"]
    make_box_scene(out, n_objects=3, scene_id="z-with-depth")
    return out


def test_scene_view_of_an_rgb_only_scene(scenes: Path):
    scene, labels = Store(scenes).load("00001")
    view = build_scene_view("00001", scene, labels)
    assert len(view.cloud.local_points) == 0 and len(view.box_segments) == 0
    assert len(view.arrows) == 0 and all(o.box is None for o in view.objects)
    assert "No depth" in view.info_markdown and "RGB only" in view.info_markdown
    assert "pen (#2) → 2. box (#1)" in view.order_markdown  # the relation is there
    # the overlay has the two boxes drawn on the image
    assert not np.array_equal(view.overlay, scene.rgb())
    assert np.array_equal(view.depth_image, placeholder_image(text=NO_DEPTH_IMAGE_TEXT))


def test_app_shows_an_rgb_only_scene_with_an_explanation(scenes: Path):
    app = StackLensApp(scenes, port=0)
    try:
        before = app.newest_client_id()
        probe = ViserProbe(app.url)
        try:
            session = app.wait_for_session(newer_than=before)
            assert session.started.wait(30)
            assert session.current_key == "00001"  # the first scene: the tab opens on it
            assert session.last_error is None, session.last_error
            info = probe.wait_for(lambda m: "No depth" in str(m.fields))
            assert "RGB only" in str(info.fields)
            probe.sync(session.client)
            assert not any(m.type == "NotificationShowMessage" for m in probe.messages())
            # and a scene with depth still shows its 3D layers afterwards
            start = len(probe.messages())
            assert session.show("z-with-depth")
            probe.wait_for(lambda m: m.type == "ArrowMessage", start=start)
        finally:
            probe.close()
    finally:
        app.stop()
