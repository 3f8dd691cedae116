"""Category-balanced object sampling (`stacklens generate --balanced`): every category about
equally often; the default draw stays what it was (by catalog weight, same random stream)."""
from __future__ import annotations

import hashlib
from collections import Counter

import numpy as np
import pytest

from sim.catalog import CATEGORIES, category_weights, sample_object

# The first 30 default draws of train objects from default_rng(123), recorded with the code
# before the balanced option existed: categories, and a hash of every drawn field.
DEFAULT_CATEGORIES = [
    "plate", "book", "plate", "box", "lego", "book", "book", "can", "duck", "can", "can", "plate",
    "book", "ball", "box", "bowl", "book", "book", "can", "book", "lego", "can", "bowl", "teddy",
    "book", "can", "bottle", "block", "box", "can"]
DEFAULT_SHA256 = "dfe387ffe82cf4c61233029aaf16c78e3e6748b17ca45331a63a591cd79db6cf"


def test_default_draw_is_unchanged():
    rng = np.random.default_rng(123)
    specs = [sample_object(rng, "train") for _ in range(30)]
    assert [s.category for s in specs] == DEFAULT_CATEGORIES
    digest = hashlib.sha256(repr([s.to_dict() for s in specs]).encode()).hexdigest()
    assert digest == DEFAULT_SHA256


def category_counts(balanced: bool, n: int = 3000, split: str = "train") -> Counter:
    rng = np.random.default_rng(7)
    return Counter(sample_object(rng, split, balanced=balanced).category for _ in range(n))


@pytest.mark.parametrize("split", ["train", "test"])
def test_balanced_draw_is_near_uniform(split):
    n = 3000
    counts = category_counts(True, n, split)
    assert set(counts) == {c.name for c in CATEGORIES}
    expected = n / len(CATEGORIES)
    # binomial sd ≈ sqrt(n p (1 − p)) ≈ 15 at 14 categories: ±25 % is > 4 sd
    for name, k in counts.items():
        assert abs(k - expected) < 0.25 * expected, (name, k, expected)


def test_weighted_draw_is_not_uniform_and_balanced_is_much_flatter():
    weighted, balanced = category_counts(False), category_counts(True)
    assert weighted.most_common(1)[0][0] == "box"
    ratio = lambda c: max(c.values()) / min(c.values())  # noqa: E731
    assert ratio(weighted) > 4 and ratio(balanced) < 1.5


def test_balanced_respects_the_category_filter():
    rng = np.random.default_rng(1)
    picked = Counter(sample_object(rng, "val", only=lambda c: c.bridge, balanced=True).category
                     for _ in range(1200))
    bridges = [c.name for c in CATEGORIES if c.bridge]
    assert set(picked) == set(bridges)
    for name in bridges:
        assert abs(picked[name] - 1200 / len(bridges)) < 0.25 * 1200 / len(bridges)


def test_category_weights():
    raw = np.array([c.weight for c in CATEGORIES])
    assert np.array_equal(category_weights(list(CATEGORIES)), raw / raw.sum())
    assert np.allclose(category_weights(list(CATEGORIES), balanced=True), 1 / len(CATEGORIES))


def test_a_lone_object_is_a_base_unless_any_category_is_asked_for():
    """A pile starts on a wide base, so by default a one-object scene only ever holds a box,
    book, plate, bowl or tray; ``lone_any_category`` (``generate --lone-any-category``) lets an isolated
    object be of every category, and the scene records it."""
    from sim.catalog import BY_NAME
    from sim.generate import make_scene
    from sim.scene_options import SceneOptions

    def lone(index: int, lone_any: bool) -> tuple[str, dict]:
        options = SceneOptions(balanced=True, lone_any_category=lone_any)
        scene = make_scene(31, index, (1, 1), "test", options=options).scene
        assert len(scene["objects"]) == 1
        return scene["objects"][0]["category"], scene["generator"]

    default = [lone(k, False) for k in range(8)]
    assert all(BY_NAME[cat].base for cat, _ in default)
    assert all("lone_any_category" not in gen for _, gen in default)
    anything = [lone(k, True) for k in range(8)]
    assert any(not BY_NAME[cat].base for cat, _ in anything)
    assert all(gen["lone_any_category"] is True for _, gen in anything)


def test_generate_cli_passes_lone_any_category(tmp_path):
    import json

    from app.cli import main

    out = tmp_path / "iso"
    assert main(["generate", "--out", str(out), "--n", "2", "--seed", "31", "--objects", "1", "1",
                 "--split", "test", "--balanced", "--lone-any-category"]) == 0
    scenes = [json.loads((d / "scene.json").read_text()) for d in sorted(out.iterdir())]
    assert len(scenes) == 2
    assert all(s["generator"]["lone_any_category"] is True for s in scenes)
