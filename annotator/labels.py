"""The editable labels of a scene: objects, grasps, relations and review status."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from datetime import datetime, timezone

STATUSES = ("unlabeled", "labeled", "reviewed", "returned")
"""*returned*: sent back by a reviewer, with ``Labels.review_comment`` saying why."""


@dataclass(frozen=True)
class Grasp:
    """A planar grasp rectangle in pixels: centre, opening ``w`` (along the gripper),
    jaw size ``h``, angle in degrees (files) — code converts to radians where it computes."""

    cx: float
    cy: float
    w: float
    h: float
    theta_deg: float

    def to_dict(self) -> dict[str, float]:
        return {"cx": self.cx, "cy": self.cy, "w": self.w, "h": self.h, "theta_deg": self.theta_deg}


@dataclass(frozen=True)
class LabeledObject:
    """An object of the scene. ``bbox`` is 0-based ``[x1, y1, x2, y2]`` with x2, y2 exclusive;
    ``instance`` is its value in instances.png (None when the capture has no instance mask)."""

    id: int
    category: str
    bbox: tuple[int, int, int, int]
    instance: int | None = None
    grasps: tuple[Grasp, ...] = ()

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "category": self.category,
            "bbox": list(self.bbox),
            "instance": self.instance,
            "grasps": [g.to_dict() for g in self.grasps],
        }


@dataclass(frozen=True, order=True)
class Relation:
    """``child`` rests on (or leans on) ``parent``: the child is grasped first. ``suggested``
    marks a relation proposed by a model and not yet confirmed by the labeller; it does not
    take part in comparisons (a suggested and a confirmed 2 → 1 are the same relation)."""

    child: int
    parent: int
    suggested: bool = field(default=False, compare=False)

    def to_dict(self) -> dict:
        d: dict = {"child": self.child, "parent": self.parent}
        if self.suggested:  # written only when set, so older readers see the usual pair
            d["suggested"] = True
        return d


@dataclass(frozen=True)
class Labels:
    objects: tuple[LabeledObject, ...] = ()
    relations: tuple[Relation, ...] = ()
    status: str = "unlabeled"
    updated_at: str | None = None
    updated_by: str | None = None
    review_comment: str | None = None

    @property
    def object_ids(self) -> list[int]:
        return [o.id for o in self.objects]

    def object(self, object_id: int) -> LabeledObject:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(object_id)

    def stamped(self, by: str, at: datetime | None = None) -> "Labels":
        """A copy marked as edited now by ``by``."""
        at = at or datetime.now(timezone.utc)
        return replace(self, updated_at=at.isoformat(timespec="seconds"), updated_by=by)

    def to_dict(self) -> dict:
        from .native_format import LABELS_SCHEMA

        return {
            "schema": LABELS_SCHEMA,
            "objects": [o.to_dict() for o in self.objects],
            "relations": [r.to_dict() for r in self.relations],
            "status": self.status,
            "updated_at": self.updated_at,
            "updated_by": self.updated_by,
            **({"review_comment": self.review_comment} if self.review_comment else {}),
        }
