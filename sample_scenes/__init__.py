"""Bundled sample scenes (native format v1), found at run time whether installed or not."""
from __future__ import annotations

from importlib import resources
from pathlib import Path


def path() -> Path:
    """Folder holding the bundled scenes."""
    return Path(str(resources.files(__name__)))
