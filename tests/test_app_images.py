"""The 2D panel images: RGB overlay with boxes and order numbers, depth colour map."""
from __future__ import annotations

import numpy as np

from annotator import LabeledObject, Labels
from app.image_views import depth_colormap, draw_overlay, placeholder_image, resize_to_width
from app.palette import object_color


def _labels() -> Labels:
    return Labels(objects=(LabeledObject(1, "cup", (10, 40, 60, 90)),
                           LabeledObject(2, "book", (100, 100, 200, 180))))


def test_overlay_keeps_size_and_leaves_input_untouched():
    rgb = np.full((240, 320, 3), 50, np.uint8)
    out = draw_overlay(rgb, _labels(), {1: 1, 2: 2})
    assert out.shape == rgb.shape and out.dtype == np.uint8
    assert np.all(rgb == 50)


def _share(region: np.ndarray, color) -> float:
    return float((region == color).all(axis=-1).mean())


def test_overlay_draws_each_box_in_its_object_colour():
    rgb = np.zeros((480, 640, 3), np.uint8)
    out = draw_overlay(rgb, _labels(), {1: 2, 2: 1})
    # the left edge of box 2 (x = 100), halfway down, away from the tag
    assert _share(out[130:150, 99:102], object_color(2)) > 0.3
    assert tuple(out[140, 150]) == (0, 0, 0)  # inside the box: untouched
    assert tuple(out[5, 600]) == (0, 0, 0)  # far away: untouched


def test_overlay_writes_the_order_tag_above_the_box():
    rgb = np.zeros((480, 640, 3), np.uint8)
    out = draw_overlay(rgb, _labels(), {1: 1, 2: 2})
    assert _share(out[26:38, 10:40], object_color(1)) > 0.3  # filled tag just above box 1
    assert not out[:20].any()  # nothing higher up


def test_overlay_tag_moves_inside_when_the_box_touches_the_top():
    rgb = np.zeros((480, 640, 3), np.uint8)
    out = draw_overlay(rgb, Labels(objects=(LabeledObject(1, "cup", (0, 0, 200, 200)),)), {1: 1})
    assert _share(out[4:16, 4:40], object_color(1)) > 0.3


def test_depth_colormap_marks_missing_depth_black_and_near_red():
    depth = np.zeros((10, 30), np.uint16)
    depth[:, 10:20] = 500  # near
    depth[:, 20:] = 1500  # far
    img = depth_colormap(depth)
    assert img.shape == (10, 30, 3) and img.dtype == np.uint8
    assert np.all(img[:, :10] == 0)
    near, far = img[5, 15].astype(int), img[5, 25].astype(int)
    assert near[0] > near[2]  # red-ish
    assert far[2] > far[0]  # blue-ish


def test_depth_colormap_of_empty_depth_is_black():
    assert not depth_colormap(np.zeros((4, 5), np.uint16)).any()


def test_placeholder_and_resize():
    img = placeholder_image(200, 100, "no scene")
    assert img.shape == (100, 200, 3)
    assert resize_to_width(np.zeros((480, 640, 3), np.uint8), 320).shape == (240, 320, 3)
    small = np.zeros((10, 20, 3), np.uint8)
    assert resize_to_width(small, 320) is small  # never upscales
