"""Object colours shared by every view, so an object has the same colour in 3D and in 2D."""
from __future__ import annotations

Color = tuple[int, int, int]

# Distinct, mid-brightness colours (readable on dark and light backgrounds).
_PALETTE: tuple[Color, ...] = (
    (230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180),
    (70, 200, 200), (240, 50, 230), (160, 200, 40), (250, 190, 190), (0, 128, 128),
    (170, 110, 40), (128, 0, 0), (110, 110, 255), (128, 128, 0), (255, 215, 0), (0, 0, 128),
)

BACKGROUND: Color = (150, 150, 150)
"""Colour of points that belong to no labelled object (instance-colour mode)."""


def object_color(object_id: int) -> Color:
    """The colour of object ``object_id`` (stable across scenes and sessions)."""
    return _PALETTE[object_id % len(_PALETTE)]
