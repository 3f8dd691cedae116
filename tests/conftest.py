import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from scene_factory import make_box_scene  # noqa: E402


@pytest.fixture
def box_scene(tmp_path: Path) -> Path:
    """A valid 4-object scene (tower of 3 boxes + one beside) in a fresh folder."""
    return make_box_scene(tmp_path / "scenes", n_objects=4, scene_id="box-scene")


@pytest.fixture(autouse=True)
def _asset_cache(tmp_path_factory, monkeypatch):
    """The generator's procedural meshes go to a per-test folder, never the user's cache."""
    monkeypatch.setenv("STACKLENS_CACHE_DIR", str(tmp_path_factory.mktemp("assets")))


@pytest.fixture
def tab(app):
    """A headless browser tab (app.probe) on the module's ``app`` fixture, and its session."""
    from app.probe import ViserProbe

    before = app.newest_client_id()
    probe = ViserProbe(app.url)
    session = app.wait_for_session(newer_than=before)
    yield probe, session
    probe.close()
