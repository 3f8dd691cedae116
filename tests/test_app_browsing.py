"""Next/previous scene keys and the neighbours to prefetch."""
from app.browsing import neighbours, step_key

KEYS = ["a", "b", "c"]


def test_step_wraps_around():
    assert step_key(KEYS, "a", 1) == "b"
    assert step_key(KEYS, "c", 1) == "a"
    assert step_key(KEYS, "a", -1) == "c"


def test_step_from_unknown_or_no_key():
    assert step_key(KEYS, None, 1) == "a"
    assert step_key(KEYS, "gone", -1) == "c"
    assert step_key([], "a", 1) is None


def test_neighbours():
    assert neighbours(KEYS, "b") == ["c", "a"]
    assert neighbours(["a", "b"], "a") == ["b"]
    assert neighbours(["a"], "a") == []
    assert neighbours(KEYS, "zzz") == []
