"""Text shown for a scene: its info card, object labels and the manipulation order."""
from __future__ import annotations

import re

from annotator import Labels, RelationGraph, Scene


def object_label(category: str, object_id: int, order: int | None) -> str:
    """``"2. cup #3"``: place in the manipulation order, category, object id."""
    prefix = f"{order}. " if order is not None else ""
    return f"{prefix}{category} #{object_id}"


def order_markdown(labels: Labels, graph: RelationGraph) -> str:
    """The manipulation order (leaves first) and the objects that can be grasped now."""
    if not labels.objects:
        return "**Manipulation order:** no objects labelled."
    steps = " → ".join(f"{k}. {labels.object(i).category} (#{i})"
                       for k, i in enumerate(graph.manipulation_order(), start=1))
    leaves = ", ".join(f"{labels.object(i).category} (#{i})" for i in graph.leaves())
    return f"**Manipulation order:** {steps}\n\n**Graspable now:** {leaves}"


def label_counts_line(labels: Labels) -> str:
    return (f"objects: {len(labels.objects)} · relations: {len(labels.relations)}"
            f" · status: {labels.status}")


_COUNTS_LINE = re.compile(r"^objects: \d+ · relations: \d+ · status: .*?(?=  $|$)", re.M)


def with_label_counts(info_markdown: str, labels: Labels) -> str:
    """``scene_info_markdown``'s text with the counts of ``labels`` (after an edit)."""
    return _COUNTS_LINE.sub(lambda _: label_counts_line(labels), info_markdown, count=1)


def scene_info_markdown(key: str, scene: Scene, labels: Labels) -> str:
    lines = [
        f"**Scene** `{scene.id}`" + ("" if key == scene.id else f" (folder `{key}`)"),
        f"source: {scene.source} · {scene.camera.width}×{scene.camera.height} px",
        label_counts_line(labels),
    ]
    if not scene.has_depth:
        lines.append(f"**No depth:** this {scene.source} scene is RGB only, so the 3D view has "
                     "no points, boxes or arrows; the boxes, relations and manipulation order "
                     "are shown on the RGB image.")
    return "  \n".join(lines)


def error_markdown(key: str, message: str) -> str:
    """Info card for a scene that could not be loaded."""
    return f"**Cannot show scene** `{key}`  \n{escape_markdown(message)}"


def escape_markdown(text: str) -> str:
    """Keep file paths and field names from being read as markdown."""
    for ch in "\\`*_[]<>#|":
        text = text.replace(ch, "\\" + ch)
    return text
