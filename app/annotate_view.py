"""What the Annotate tab draws after an edit: plain data from the cached scene view and the
current labels (no viser here, so every highlight and list is unit-tested).

An edit of relations, categories or status changes no geometry: the object boxes and
centroids of the cached ``SceneViewData`` are reused and only the order, arrows, boxes' colours
and texts are recomputed — milliseconds, so the result reaches the tab at once.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import viser.transforms as vtf

from annotator import Camera, Grasp, Labels, Relation, RelationGraph
from annotator.edits import object_name, unrelated_objects

from .palette import Color
from .scene_view import (CLEARANCE, ObjectView, SceneViewData, arrow_style, box_line_segments,
                         relation_arrows)
from .text_views import order_markdown, with_label_counts

DIM: Color = (185, 185, 185)
HIGHLIGHT: Color = (255, 200, 0)
SUGGESTED_NOTE = "suggested"


@dataclass(frozen=True)
class Selection:
    """Per tab: the selected object, the selected relation, and the object waiting for its
    parent in a click-to-relate (with extra parents gathered by shift-click)."""

    object: int | None = None
    relation: tuple[int, int] | None = None
    pending_child: int | None = None
    extra_parents: tuple[int, ...] = ()


def valid_selection(selection: Selection, labels: Labels) -> Selection:
    """Drop what no longer exists after an edit (another tab may have deleted it)."""
    ids = set(labels.object_ids)
    rel = selection.relation
    return Selection(
        selection.object if selection.object in ids else None,
        rel if rel is not None and Relation(*rel) in labels.relations else None,
        selection.pending_child if selection.pending_child in ids else None,
        tuple(i for i in selection.extra_parents if i in ids))


def relabel_view(view: SceneViewData, labels: Labels) -> SceneViewData:
    """``view`` with the order, categories, arrows and texts of ``labels``. Objects the cached
    view has no geometry for (just added) are listed without a 3D box until it is rebuilt."""
    graph = RelationGraph.from_labels(labels)
    order = graph.order_index()
    old = {o.id: o for o in view.objects}
    objects = tuple(
        ObjectView(o.id, o.category, old[o.id].color, order[o.id], old[o.id].box,
                   old[o.id].centroid) if o.id in old else
        ObjectView(o.id, o.category, (128, 128, 128), order[o.id], None, None)
        for o in labels.objects)
    segments, segment_colors = box_line_segments(objects, margin=0.005 * view.size)
    arrows, arrow_colors = relation_arrows(labels, objects, _camera_of(view), CLEARANCE * view.size)
    return replace(view, objects=objects, box_segments=segments, box_colors=segment_colors,
                   arrows=arrows, arrow_colors=arrow_colors,
                   arrow_style=arrow_style(arrows, view.size),
                   order_markdown=order_markdown(labels, graph),
                   info_markdown=with_label_counts(view.info_markdown, labels))


def _camera_of(view: SceneViewData) -> Camera:
    """The capture camera's pose, from the frustum the view keeps (``relation_arrows`` needs
    only ``T_world_camera`` to float arrows in front of the objects)."""
    T = np.eye(4)
    T[:3, :3] = vtf.SO3(np.asarray(view.frustum.wxyz, dtype=np.float64)).as_matrix()
    T[:3, 3] = view.frustum.position
    return Camera(1, 1, np.eye(3), T)


def drawn_relations(labels: Labels, objects: tuple[ObjectView, ...]) -> list[Relation]:
    """The relations ``relation_arrows`` draws, in its order (both ends have 3D points)."""
    by_id = {o.id: o for o in objects}
    return [r for r in labels.relations
            if by_id.get(r.child) is not None and by_id[r.child].centroid is not None
            and by_id.get(r.parent) is not None and by_id[r.parent].centroid is not None]


def highlight_colors(relations: list[Relation], base: np.ndarray, selection: Selection
                     ) -> np.ndarray:
    """Arrow colours: with an object selected, its in- and out-edges keep their colour and the
    rest is dimmed; a selected relation is drawn in the highlight colour."""
    colors = np.array(base, dtype=np.uint8, copy=True)
    if selection.object is None and selection.relation is None:
        return colors
    for k, r in enumerate(relations):
        if selection.relation == (r.child, r.parent):
            colors[k] = HIGHLIGHT
        elif selection.object is None or selection.object not in (r.child, r.parent):
            colors[k] = DIM
    return colors


def box_highlight_colors(objects: tuple[ObjectView, ...], base: np.ndarray,
                         selection: Selection) -> np.ndarray:
    """Box edge colours (12 segments per object with a box): the selected (or pending) object
    in the highlight colour, its neighbours as they are, the rest dimmed."""
    colors = np.array(base, dtype=np.uint8, copy=True)
    focus = selection.pending_child if selection.pending_child is not None else selection.object
    if focus is None:
        return colors
    k = 0
    for obj in objects:
        if obj.box is None:
            continue
        if obj.id == focus or obj.id in selection.extra_parents:
            colors[12 * k:12 * (k + 1)] = HIGHLIGHT
        k += 1
    return colors


def objects_markdown(labels: Labels, selection: Selection) -> str:
    """The object list with each one's parents and children, the unrelated objects to
    confirm, and the relations still marked as suggested."""
    if not labels.objects:
        return "**No objects.** Drag a rectangle in the 3D view (hold Shift) to add one."
    graph = RelationGraph.from_labels(labels)
    suggested = {(r.child, r.parent) for r in labels.relations if r.suggested}
    lines = []
    for o in labels.objects:
        mark = "▶ " if o.id == selection.object else ""
        parents = ", ".join(f"#{p}" + ("?" if (o.id, p) in suggested else "")
                            for p in graph.parents(o.id))
        lines.append(f"{mark}**{object_name(labels, o.id)}**"
                     + (f" rests on {parents}" if parents else "")
                     + (f" · {len(o.grasps)} grasp(s)" if o.grasps else ""))
    out = "  \n".join(lines)
    alone = unrelated_objects(labels)
    if alone and len(labels.objects) > 1:
        out += ("\n\n**No relation (confirm they stand alone):** "
                + ", ".join(object_name(labels, i) for i in alone))
    if suggested:
        out += f"\n\n*{len(suggested)} relation(s) suggested (marked ?), not yet accepted.*"
    return out


def status_markdown(labels: Labels, user: str) -> str:
    text = f"**Status:** {labels.status}"
    if labels.review_comment:
        text += f"  \n**Reviewer:** {labels.review_comment}"
    if labels.updated_by:
        when = f" at {labels.updated_at}" if labels.updated_at else ""
        text += f"  \nlast edit by {labels.updated_by}{when}"
    return text + f"  \nyou are **{user}**"


def suggestion_markdown(source: str, added: int, left_out: int) -> str:
    """What Suggest did, under the buttons."""
    mine = "they contradict relations you confirmed, which stay as they are."
    if not added:
        return (f"Nothing new from {source}: " + (f"{left_out} suggestion(s) left out, {mine}"
                                                  if left_out else "it agrees with your relations."))
    text = f"{added} relation(s) suggested by {source} (marked ?)."
    if left_out:
        text += f" {left_out} more left out: {mine}"
    return text + " Accept all (A) or fix them."


def prompt_markdown(labels: Labels, selection: Selection, mode: str) -> str:
    """One line telling the labeller what the next click does."""
    if mode == "grasp":
        return "**Grasp:** click the two finger contacts on the selected object (Esc cancels)."
    if selection.pending_child is not None:
        extra = "".join(f", {object_name(labels, i)}" for i in selection.extra_parents)
        return (f"**{object_name(labels, selection.pending_child)}** rests on{extra} … click "
                "the object below it (Shift-click to add several; Esc cancels).")
    if selection.relation is not None:
        c, p = selection.relation
        return (f"Relation **{object_name(labels, c)} rests on {object_name(labels, p)}** "
                "selected: F flips, X deletes.")
    return "Click an object, then the object it rests on."


def grasp_corners(grasp: Grasp) -> np.ndarray:
    """(4, 2) image corners of a grasp rectangle: ``w`` along ``theta_deg`` (the opening
    between the fingers), ``h`` across it (the jaws)."""
    t = np.deg2rad(grasp.theta_deg)
    along = np.array([np.cos(t), np.sin(t)]) * grasp.w / 2
    across = np.array([-np.sin(t), np.cos(t)]) * grasp.h / 2
    c = np.array([grasp.cx, grasp.cy])
    return np.stack([c - along - across, c + along - across, c + along + across,
                     c - along + across])


def draw_grasps(image: np.ndarray, labels: Labels, selected: int | None) -> np.ndarray:
    """``image`` (the full-size overlay) with every grasp rectangle; the jaws (the ``h``
    sides) are drawn thick, the selected object's grasps in the highlight colour."""
    out = image
    scale = max(image.shape[:2]) / 640.0
    for obj in labels.objects:
        color = HIGHLIGHT if obj.id == selected else (255, 255, 255)
        for g in obj.grasps:
            p = np.round(grasp_corners(g)).astype(np.int32)
            cv2.line(out, tuple(p[0]), tuple(p[1]), color, max(1, round(scale)), cv2.LINE_AA)
            cv2.line(out, tuple(p[2]), tuple(p[3]), color, max(1, round(scale)), cv2.LINE_AA)
            cv2.line(out, tuple(p[1]), tuple(p[2]), color, max(2, round(3 * scale)), cv2.LINE_AA)
            cv2.line(out, tuple(p[3]), tuple(p[0]), color, max(2, round(3 * scale)), cv2.LINE_AA)
    return out


def grasp_segments(labels: Labels, depth_m: np.ndarray, camera: Camera, selected: int | None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Grasp rectangles in 3D: the image corners back-projected at the depth under the grasp
    centre, as (4·G, 2, 3) world segments with per-vertex colours."""
    segs, colors = [], []
    h, w = depth_m.shape
    T = np.asarray(camera.T_world_camera, np.float64)
    K = np.asarray(camera.K, np.float64)
    for obj in labels.objects:
        color = HIGHLIGHT if obj.id == selected else (255, 255, 255)
        for g in obj.grasps:
            x, y = int(np.clip(g.cx, 0, w - 1)), int(np.clip(g.cy, 0, h - 1))
            window = depth_m[max(0, y - 3):y + 4, max(0, x - 3):x + 4]
            if not np.any(window > 0):
                continue
            z = float(np.median(window[window > 0]))
            uv = grasp_corners(g)
            cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z,
                            np.full(4, z)], axis=1)
            world = cam @ T[:3, :3].T + T[:3, 3]
            segs.extend([world[[k, (k + 1) % 4]] for k in range(4)])
            colors.extend([[color, color]] * 4)
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.asarray(segs, np.float32), np.asarray(colors, np.uint8)
