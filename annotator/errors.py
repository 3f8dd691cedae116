"""Errors that name the file and field at fault, so a user can fix the input."""
from __future__ import annotations

from pathlib import Path


class FormatError(ValueError):
    """A scene or label file does not match the native format.

    The message always reads ``<file>: <field>: <what was expected>`` so the CLI and the app
    can show it verbatim.
    """

    def __init__(self, path: Path | str, field: str, expected: str) -> None:
        self.path = Path(path)
        self.field = field
        self.expected = expected
        super().__init__(f"{self.path}: {field}: {expected}")


class RelationError(ValueError):
    """A set of relations is not a valid manipulation relationship graph."""

    def __init__(self, message: str, objects: tuple[int, ...] = ()) -> None:
        self.objects = objects
        super().__init__(message)
