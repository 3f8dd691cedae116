"""How a generated scene's objects are drawn: the options of ``stacklens generate``.

The defaults make the standard datasets. Each option that is set is recorded in the scene's
``generator`` record, and one that is not set is left out of it, so default scenes stay
byte-identical to those made before the option existed.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

MAX_SIZE_STRETCH = 0.5  # beyond ±50 % a procedural shape's parts can cross (neck wider than body)


@dataclass(frozen=True)
class SceneOptions:
    """``balanced``: categories drawn uniformly instead of by catalog weight (boxes and books no
    longer dominate). ``lone_any_category``: a scene of one object may hold any category (by
    default it is a wide base, as the first object of every pile is), for isolated-object sets.
    ``size_stretch``: each size of each object (box sides, radii, heights, mesh axes) is
    multiplied by its own factor drawn from U(1 − s, 1 + s), so a category's shapes vary beyond
    its few catalog variants."""

    balanced: bool = False
    lone_any_category: bool = False
    size_stretch: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.size_stretch <= MAX_SIZE_STRETCH:
            raise ValueError(f"size_stretch must be in [0, {MAX_SIZE_STRETCH}], "
                             f"got {self.size_stretch}")

    def generator_fields(self) -> dict[str, Any]:
        """The options that are set, as recorded in scene.json ``generator``."""
        fields: dict[str, Any] = {}
        if self.balanced:
            fields["balanced"] = True
        if self.lone_any_category:
            fields["lone_any_category"] = True
        if self.size_stretch:
            fields["size_stretch"] = self.size_stretch
        return fields
