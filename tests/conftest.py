import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from scene_factory import make_box_scene  # noqa: E402


@pytest.fixture
def box_scene(tmp_path: Path) -> Path:
    """A valid 4-object scene (tower of 3 boxes + one beside) in a fresh folder."""
    return make_box_scene(tmp_path / "scenes", n_objects=4, scene_id="box-scene")
