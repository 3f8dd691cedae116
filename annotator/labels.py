"""The editable labels of a scene: objects, grasps, relations and review status."""
from __future__ import annotations

from dataclasses import dataclass, replace
from datetime import datetime, timezone

STATUSES = ("unlabeled", "labeled", "reviewed")


@dataclass(frozen=True)
class Grasp:
    """A planar grasp rectangle in pixels: centre, opening ``w`` (along the gripper),
    jaw size ``h``, angle in degrees (files) — code converts to radians where it computes.
    Simulated grasps also keep the two finger ``contacts`` on the object (world metres, as the
    scene was captured) and the gripper's ``approach`` direction (world unit vector)."""

    cx: float
    cy: float
    w: float
    h: float
    theta_deg: float
    contacts: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    approach: tuple[float, float, float] | None = None

    def to_dict(self) -> dict:
        out: dict = {"cx": self.cx, "cy": self.cy, "w": self.w, "h": self.h,
                     "theta_deg": self.theta_deg}
        if self.contacts is not None:  # optional: files without them stay as they were
            out["contacts"] = [list(c) for c in self.contacts]
        if self.approach is not None:
            out["approach"] = list(self.approach)
        return out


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
    """``child`` rests on (or leans on) ``parent``: the child is grasped first."""

    child: int
    parent: int

    def to_dict(self) -> dict[str, int]:
        return {"child": self.child, "parent": self.parent}


@dataclass(frozen=True)
class Labels:
    objects: tuple[LabeledObject, ...] = ()
    relations: tuple[Relation, ...] = ()
    status: str = "unlabeled"
    updated_at: str | None = None
    updated_by: str | None = None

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
        }
