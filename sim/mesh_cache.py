"""A cache folder of generated OBJ meshes (PyBullet loads visual meshes from files).

Files are named by a hash of what they were built from and written atomically, so parallel
workers can share the cache and a file is never half-written. The folder is outside the
package, so this works from a read-only install.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import trimesh

ENV_VAR = "STACKLENS_CACHE_DIR"


def cache_dir() -> Path:
    """``$STACKLENS_CACHE_DIR``, else ``$XDG_CACHE_HOME/stacklens/assets`` (default
    ``~/.cache``), else a per-user folder in the temporary directory when those are read-only."""
    env = os.environ.get(ENV_VAR)
    if env:
        candidates = [Path(env)]
    else:
        xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        candidates = [Path(xdg) / "stacklens" / "assets",
                      Path(tempfile.gettempdir()) / f"stacklens-assets-{os.getuid()}"]
    for folder in candidates:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder
    raise OSError(f"no writable cache folder among {[str(c) for c in candidates]}; set {ENV_VAR}")


def cache_key(name: str, params: dict) -> str:
    digest = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:12]
    return f"{name}-{digest}"


def cached_obj(name: str, params: dict, build: Callable[[], trimesh.Trimesh]) -> Path:
    """Path of the OBJ for ``(name, params)``, building and writing it with ``build`` once."""
    path = cache_dir() / f"{cache_key(name, params)}.obj"
    if path.exists():
        return path
    text = trimesh.exchange.obj.export_obj(build(), include_normals=True, include_texture=False,
                                           header=None)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)  # atomic: concurrent workers write identical bytes
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
