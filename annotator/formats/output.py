"""Writing converted scenes into the output folder, and nowhere else.

Each scene is written into a hidden staging folder inside ``out`` and renamed into place when
complete, so an interrupted import never leaves a half-written scene (the Store ignores hidden
folders). Scene ids become folder names, so they are checked to be plain names.
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..labels import Labels
from ..native_format import write_scene
from ..validation import find_scenes
from .report import ImportReport

SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def check_scene_id(scene_id: str) -> str | None:
    """Why ``scene_id`` cannot be a folder name, or None when it can."""
    if not SAFE_ID.match(scene_id) or scene_id in (".", ".."):
        return (f"scene id {scene_id!r} is not a plain folder name "
                "(letters, digits, '.', '_', '-'; at most 128)")
    return None


def prepare_out(out: Path) -> Path:
    """Create the output folder; refuse a path that exists and is not a folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FormatError(out, "--out", "a folder (a file of that name exists)")
    out.mkdir(parents=True, exist_ok=True)
    return out


def export_sources(src: Path, out: Path) -> tuple[list[Path], ImportReport, Path]:
    """The scene folders below ``src`` (a scene or a folder of scenes) to export, a report
    already holding the layout problems found there, and the prepared output folder."""
    folders, layout = find_scenes(Path(src))
    report = ImportReport()
    for p in layout:
        report.problem(p.path, 0, f"{p.field}: {p.expected}")
    if not folders:
        raise FormatError(src, "folder", "a scene folder or a folder of scenes")
    return folders, report, prepare_out(out)


def scene_target(out: Path, scene_id: str) -> tuple[Path | None, str | None]:
    """The folder for ``scene_id`` in ``out`` and None, or None and why it cannot be written
    (a bad id, or a scene of that id already there: it is kept, never overwritten)."""
    why = check_scene_id(scene_id)
    if why:
        return None, why
    target = Path(out) / scene_id
    if target.exists() or target.is_symlink():
        return None, (f"scene {scene_id!r} exists in {out} already "
                      "(kept as it is; remove it to import again)")
    return target, None


def write_scene_folder(target: Path, scene: dict, labels: Labels, rgb: np.ndarray | Path,
                       depth: np.ndarray | None, instances: np.ndarray | None = None) -> None:
    """Write a whole scene into a staging folder next to ``target``, then rename it. ``rgb``
    may be the source image file, copied byte for byte."""
    stage = Path(tempfile.mkdtemp(prefix=f".import-{target.name}-", dir=target.parent))
    try:
        write_scene(stage, scene, labels, rgb, depth, instances)
        os.rename(stage, target)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
