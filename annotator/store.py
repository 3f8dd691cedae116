"""A folder of scenes: fast listing, lazy loading, atomic label saves.

Each sub-folder holding a ``scene.json`` is a scene; its folder name is its key. Listing only
stats folders; per-scene summaries (object and relation counts, status) are read lazily and
cached in ``.stacklens-index.json`` keyed by the labels file's modification time, so a store of
thousands of scenes opens in well under a second the second time.
"""
from __future__ import annotations

import os
import threading
from dataclasses import asdict, dataclass
from pathlib import Path

from .atomic import write_json_atomic
from .errors import FormatError
from .labels import Labels
from .native_format import LABELS_FILE, SCENE_FILE, load_labels, load_scene, read_json, save_labels
from .scene import Scene

INDEX_FILE = ".stacklens-index.json"
INDEX_VERSION = 1


@dataclass(frozen=True)
class SceneSummary:
    key: str
    n_objects: int
    n_relations: int
    status: str
    error: str | None = None


class Store:
    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FormatError(self.root, "folder", "an existing folder of scenes")
        self._lock = threading.Lock()
        self._keys: list[str] | None = None
        self._summaries: dict[str, tuple[float, SceneSummary]] = {}
        self._index_dirty = False
        self._load_index()

    # -- listing ---------------------------------------------------------------------------
    def keys(self, refresh: bool = False) -> list[str]:
        """Sorted folder names of the scenes in this store."""
        with self._lock:
            if self._keys is None or refresh:
                keys = []
                with os.scandir(self.root) as it:
                    for entry in it:
                        if (entry.is_dir() and not entry.name.startswith(".")
                                and os.path.exists(os.path.join(entry.path, SCENE_FILE))):
                            keys.append(entry.name)
                self._keys = sorted(keys)
            return list(self._keys)

    def __len__(self) -> int:
        return len(self.keys())

    def __contains__(self, key: str) -> bool:
        return self._safe_dir(key, must_exist=False).joinpath(SCENE_FILE).exists()

    def summary(self, key: str) -> SceneSummary:
        """Counts and status of one scene, from the cache when the labels are unchanged."""
        folder = self._safe_dir(key)
        labels_path = folder / LABELS_FILE
        mtime = labels_path.stat().st_mtime if labels_path.exists() else 0.0
        with self._lock:
            cached = self._summaries.get(key)
            if cached and cached[0] == mtime:
                return cached[1]
        try:
            data = read_json(labels_path) if mtime else {}
            summary = SceneSummary(key, len(data.get("objects", [])),
                                   len(data.get("relations", [])),
                                   str(data.get("status", "unlabeled")))
        except FormatError as exc:
            summary = SceneSummary(key, 0, 0, "error", str(exc))
        with self._lock:
            self._summaries[key] = (mtime, summary)
            self._index_dirty = True
        return summary

    def summaries(self) -> list[SceneSummary]:
        out = [self.summary(k) for k in self.keys()]
        self.flush_index()
        return out

    # -- loading and saving ----------------------------------------------------------------
    def scene_dir(self, key: str) -> Path:
        return self._safe_dir(key)

    def load(self, key: str) -> tuple[Scene, Labels]:
        """Scene and labels, fully validated (boxes checked against the camera)."""
        folder = self._safe_dir(key)
        scene = load_scene(folder)
        return scene, load_labels(folder, scene.camera)

    def save_labels(self, key: str, labels: Labels, camera=None) -> None:
        folder = self._safe_dir(key)
        save_labels(folder, labels, camera)
        with self._lock:
            self._summaries.pop(key, None)

    # -- internals -------------------------------------------------------------------------
    def _safe_dir(self, key: str, must_exist: bool = True) -> Path:
        # A key is a folder name: no separators, no parent references, no hidden folders.
        if (not isinstance(key, str) or not key or key in (".", "..") or key.startswith(".")
                or "/" in key or "\\" in key or "\0" in key):
            raise FormatError(self.root, "scene", f"a scene folder name, not {key!r}")
        folder = self.root / key
        if must_exist and not (folder / SCENE_FILE).exists():
            raise FormatError(folder, SCENE_FILE, "an existing scene (no scene.json here)")
        return folder

    def _load_index(self) -> None:
        path = self.root / INDEX_FILE
        if not path.exists():
            return
        try:
            data = read_json(path)
            if data.get("version") != INDEX_VERSION:
                return
            for key, entry in data.get("scenes", {}).items():
                mtime = float(entry.pop("mtime"))
                self._summaries[key] = (mtime, SceneSummary(**entry))
        except (FormatError, TypeError, ValueError, KeyError, AttributeError):
            self._summaries = {}  # a damaged cache is rebuilt, never trusted

    def flush_index(self) -> None:
        """Persist the summary cache (best effort: a read-only store still works)."""
        with self._lock:
            if not self._index_dirty:
                return
            scenes = {k: {"mtime": m, **asdict(s)} for k, (m, s) in self._summaries.items()}
            self._index_dirty = False
        try:
            write_json_atomic(self.root / INDEX_FILE, {"version": INDEX_VERSION, "scenes": scenes})
        except OSError:
            pass
