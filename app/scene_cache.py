"""Per-scene render data, computed once and shared by all browser tabs (thread-safe LRU).

An entry is keyed by the scene's folder name and the modification times of its files, so a
scene whose labels were saved (or images rewritten) is recomputed on its next request.
"""
from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from annotator import Labels, Scene, Store

from .scene_view import SceneViewData, build_scene_view

Builder = Callable[[str, Scene, Labels], SceneViewData]


class SceneCache:
    def __init__(self, store: Store, capacity: int = 16,
                 builder: Builder = build_scene_view) -> None:
        self.store = store
        self.capacity = capacity
        self._builder = builder
        self._lock = threading.Lock()
        self._entries: OrderedDict[str, tuple[tuple, SceneViewData]] = OrderedDict()
        self._prefetcher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="prefetch")

    def get(self, key: str) -> SceneViewData:
        """Render data of scene ``key``; raises FormatError when the scene cannot be read."""
        stamp = self._stamp(key)
        with self._lock:
            hit = self._entries.get(key)
            if hit is not None and hit[0] == stamp:
                self._entries.move_to_end(key)
                return hit[1]
        scene, labels = self.store.load(key)
        view = self._builder(key, scene, labels)
        with self._lock:
            self._entries[key] = (stamp, view)
            self._entries.move_to_end(key)
            while len(self._entries) > self.capacity:
                self._entries.popitem(last=False)
        return view

    def prefetch(self, keys: list[str]) -> list[Future]:
        """Compute ``keys`` in the background (errors are kept for the real request)."""
        return [self._prefetcher.submit(self._quiet_get, k) for k in keys if not self.cached(k)]

    def wait_idle(self, timeout: float | None = None) -> None:
        """Block until the prefetches submitted so far are done (tests, benchmarks)."""
        self._prefetcher.submit(lambda: None).result(timeout)

    def cached(self, key: str) -> bool:
        with self._lock:
            hit = self._entries.get(key)
        try:
            return hit is not None and hit[0] == self._stamp(key)
        except Exception:
            return False

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def close(self) -> None:
        self._prefetcher.shutdown(wait=False, cancel_futures=True)

    def _quiet_get(self, key: str) -> None:
        try:
            self.get(key)
        except Exception:  # a bad scene is reported when a tab asks for it
            pass

    def _stamp(self, key: str) -> tuple:
        folder = self.store.scene_dir(key)
        return tuple(_mtime(folder / name) for name in sorted(os.listdir(folder))
                     if not name.startswith("."))


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return -1
