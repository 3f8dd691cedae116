"""Pure logic behind the Annotate tab: relabelled views, highlights, texts, picking."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annotator import Grasp, Relation, Store, edits
from app.annotate_view import (DIM, HIGHLIGHT, Selection, box_highlight_colors,
                               drawn_relations, highlight_colors, objects_markdown,
                               prompt_markdown, relabel_view, valid_selection)
from app.picking import (capture_rect_from_screen, grasp_from_contacts, nearest_point_on_ray,
                         project_viewer)
from app.scene_view import build_scene_view


@pytest.fixture
def scene_view(box_scene: Path):
    scene, labels = Store(box_scene.parent).load("box-scene")
    return scene, labels, build_scene_view("box-scene", scene, labels)


def test_relabel_matches_a_full_rebuild(scene_view):
    scene, labels, view = scene_view
    new = edits.add_relations(edits.remove_relation(labels, 3, 2), 4, [3])
    fast = relabel_view(view, new)
    full = build_scene_view("box-scene", scene, new)
    np.testing.assert_allclose(fast.arrows, full.arrows, atol=1e-5)
    np.testing.assert_array_equal(fast.arrow_colors, full.arrow_colors)
    np.testing.assert_allclose(fast.box_segments, full.box_segments)
    assert fast.order_markdown == full.order_markdown
    assert [o.order for o in fast.objects] == [o.order for o in full.objects]


def test_highlight_keeps_the_selected_objects_edges(scene_view):
    _, labels, view = scene_view
    rels = drawn_relations(labels, view.objects)
    colors = highlight_colors(rels, view.arrow_colors, Selection(object=3))
    for k, r in enumerate(rels):
        expected = view.arrow_colors[k] if 3 in (r.child, r.parent) else DIM
        assert tuple(colors[k]) == tuple(expected)
    sel = highlight_colors(rels, view.arrow_colors, Selection(relation=(2, 1)))
    assert tuple(sel[rels.index(Relation(2, 1))]) == HIGHLIGHT
    boxes = box_highlight_colors(view.objects, view.box_colors, Selection(object=2))
    assert np.all(boxes[12:24] == HIGHLIGHT) and np.all(boxes[:12] == view.box_colors[:12])


def test_texts(scene_view):
    _, labels, _ = scene_view
    sugg = edits.replace_relations(labels, [(2, 1)])
    md = objects_markdown(sugg, Selection(object=2))
    assert "▶ **book #2** rests on #1?" in md and "No relation" in md and "suggested" in md
    assert "box #3** rests on" in prompt_markdown(labels, Selection(pending_child=3), "relate")
    assert valid_selection(Selection(object=9, relation=(2, 1)), labels) == Selection(
        relation=(2, 1))


def test_screen_rectangle_to_image_rectangle(scene_view):
    """Seen from the capture camera itself, a screen rectangle is the image rectangle."""
    import viser.transforms as vtf

    scene, labels, _ = scene_view
    cam = scene.camera
    T = cam.T_world_camera
    wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz
    fov = 2 * np.arctan2(cam.height / 2, cam.K[1, 1])
    x1, y1, x2, y2 = labels.object(4).bbox
    rect = capture_rect_from_screen(scene.depth_m(), cam, T[:3, 3], wxyz, fov,
                                    cam.width / cam.height, (x1 / cam.width, y1 / cam.height),
                                    (x2 / cam.width, y2 / cam.height), stride=1)
    assert np.allclose(rect, (x1, y1, x2, y2), atol=2)
    pts = np.array([[0.0, 0.0, 0.05]])
    uv, front = project_viewer(pts, T[:3, 3], wxyz, fov, cam.width / cam.height)
    assert front[0] and np.allclose(uv[0] * [cam.width, cam.height], [cam.width / 2,
                                                                     cam.height / 2], atol=1)


def test_click_ray_and_grasp_from_two_contacts(scene_view):
    scene, _, _ = scene_view
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.0, 0.0]])
    hit = nearest_point_on_ray(pts, np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0]))
    assert np.allclose(hit, [0.0, 0.0, 1.0])  # the nearer point on the ray (visible surface)
    a, b = np.array([-0.05, 0.0, 0.1]), np.array([0.05, 0.0, 0.1])
    g = grasp_from_contacts(scene.camera, a, b)
    assert isinstance(g, Grasp) and g.w > 10 and g.h == 20.0
    T, K = scene.camera.T_world_camera, scene.camera.K
    uv = ((np.stack([a, b]) - T[:3, 3]) @ T[:3, :3]) @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    assert np.allclose([g.cx, g.cy], uv.mean(0))
    assert np.isclose(g.theta_deg, np.degrees(np.arctan2(*(uv[1] - uv[0])[::-1])))
    with pytest.raises(ValueError, match="same pixel"):
        grasp_from_contacts(scene.camera, a, a)


def test_grasp_drawn_in_2d_and_3d(scene_view):
    from app.annotate_view import draw_grasps, grasp_corners, grasp_segments

    scene, labels, _ = scene_view
    g = Grasp(320.0, 200.0, 60.0, 20.0, 90.0)
    corners = grasp_corners(g)
    assert np.allclose(corners.mean(0), [320, 200])
    assert np.isclose(np.linalg.norm(corners[1] - corners[0]), 60)  # the opening along theta
    assert np.allclose(corners[1] - corners[0], [0, 60], atol=1e-9)
    with_grasp = edits.add_grasp(labels, 1, g)
    img = draw_grasps(scene.rgb().copy(), with_grasp, None)
    assert (img != scene.rgb()).any()
    segs, colors = grasp_segments(with_grasp, scene.depth_m(), scene.camera, 1)
    assert segs.shape == (4, 2, 3) and np.all(colors == (255, 200, 0))
    assert np.isclose(np.linalg.norm(segs[0, 1] - segs[0, 0]) > 0, True)


def test_what_suggest_did_in_words():
    from app.annotate_view import suggestion_markdown

    assert suggestion_markdown("the baseline", 2, 0) == (
        "2 relation(s) suggested by the baseline (marked ?). Accept all (A) or fix them.")
    assert "1 more left out: they contradict" in suggestion_markdown("the baseline", 2, 1)
    assert suggestion_markdown("the baseline", 0, 0) == (
        "Nothing new from the baseline: it agrees with your relations.")
    assert "Nothing new" in suggestion_markdown("x", 0, 3) and "3 suggestion(s) left out" in \
        suggestion_markdown("x", 0, 3)
