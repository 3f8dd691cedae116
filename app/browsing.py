"""Moving through the sorted scene keys of a store: next, previous, neighbours to prefetch."""
from __future__ import annotations


def step_key(keys: list[str], current: str | None, delta: int) -> str | None:
    """The key ``delta`` places after ``current``, wrapping around. From an unknown (or no)
    current key, +1 gives the first key and -1 the last. None when there are no keys."""
    if not keys:
        return None
    if current in keys:
        return keys[(keys.index(current) + delta) % len(keys)]
    return keys[0] if delta >= 0 else keys[-1]


def neighbours(keys: list[str], key: str) -> list[str]:
    """The keys after and before ``key`` (what a user most likely opens next)."""
    if key not in keys or len(keys) < 2:
        return []
    return list(dict.fromkeys(k for k in (step_key(keys, key, 1), step_key(keys, key, -1))
                              if k is not None and k != key))
