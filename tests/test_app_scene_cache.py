"""Per-scene render data: computed once, shared, recomputed when the scene's files change."""
from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from annotator import FormatError, Store
from app.scene_cache import SceneCache
from app.scene_view import build_scene_view
from scene_factory import make_box_scene


class CountingBuilder:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def __call__(self, key, scene, labels):
        self.calls.append(key)
        return build_scene_view(key, scene, labels)


@pytest.fixture
def store(tmp_path: Path) -> Store:
    for n, key in ((3, "a"), (4, "b"), (3, "c")):
        make_box_scene(tmp_path, n_objects=n, scene_id=key)
    return Store(tmp_path)


def test_second_get_is_served_from_the_cache(store: Store):
    builder = CountingBuilder()
    cache = SceneCache(store, builder=builder)
    first = cache.get("a")
    assert cache.get("a") is first
    assert builder.calls == ["a"]


def test_saved_labels_invalidate_the_entry(store: Store):
    builder = CountingBuilder()
    cache = SceneCache(store, builder=builder)
    cache.get("a")
    labels_file = store.scene_dir("a") / "labels.json"
    later = time.time() + 5
    os.utime(labels_file, (later, later))
    cache.get("a")
    assert builder.calls == ["a", "a"]


def test_least_recently_used_entry_is_evicted(store: Store):
    builder = CountingBuilder()
    cache = SceneCache(store, capacity=2, builder=builder)
    for key in ("a", "b", "a", "c", "a", "b"):
        cache.get(key)
    assert builder.calls == ["a", "b", "c", "b"]


def test_bad_scene_raises_format_error_and_is_not_cached(store: Store):
    (store.scene_dir("b") / "rgb.png").unlink()
    cache = SceneCache(store)
    with pytest.raises(FormatError, match="rgb.png"):
        cache.get("b")
    assert not cache.cached("b")


def test_prefetch_fills_the_cache_in_the_background(store: Store):
    cache = SceneCache(store)
    for future in cache.prefetch(["b", "c"]):
        future.result(timeout=30)
    assert cache.cached("b") and cache.cached("c")
    assert cache.prefetch(["b"]) == []  # nothing left to do
    cache.close()
