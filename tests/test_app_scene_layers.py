"""SceneLayers against a real viser server: nodes sent, toggled by .visible, recoloured."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import viser

from annotator import Labels, Store
from app.scene_layers import LAYERS, SceneLayers
from app.scene_view import build_scene_view


@pytest.fixture(scope="module")
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


@pytest.fixture
def view(box_scene: Path):
    scene, labels = Store(box_scene.parent).load("box-scene")
    return build_scene_view("box-scene", scene, labels)


def test_draw_sends_one_node_per_layer(server, view):
    layers = SceneLayers(server.scene)
    layers.draw(view)
    for name in LAYERS:
        assert layers.node(name) is not None, name
    for obj in view.objects:
        assert server.scene.get_handle_by_name(f"/scene/labels/{obj.id}") is not None
    points = layers.node("points")
    np.testing.assert_array_equal(points.colors, view.cloud.rgb_colors)
    layers.clear()


def test_toggles_flip_visibility_without_resending(server, view):
    layers = SceneLayers(server.scene)
    layers.draw(view)
    node = layers.node("boxes")
    layers.set_visible("boxes", False)
    assert layers.node("boxes") is node and not node.visible
    layers.set_visible("boxes", True)
    assert node.visible
    with pytest.raises(ValueError):
        layers.set_visible("teapot", False)
    layers.clear()


def test_hidden_layer_stays_hidden_on_the_next_scene(server, view):
    layers = SceneLayers(server.scene)
    layers.draw(view)
    layers.set_visible("arrows", False)
    layers.draw(view)
    assert not layers.node("arrows").visible
    layers.clear()


def test_colour_mode_switches_point_colours(server, view):
    layers = SceneLayers(server.scene)
    layers.draw(view)
    layers.set_color_mode("instances")
    np.testing.assert_array_equal(layers.node("points").colors, view.cloud.instance_colors)
    layers.set_color_mode("rgb")
    np.testing.assert_array_equal(layers.node("points").colors, view.cloud.rgb_colors)
    with pytest.raises(ValueError):
        layers.set_color_mode("sepia")  # type: ignore[arg-type]
    layers.clear()


def test_scene_without_relations_has_no_arrows_node(server, box_scene: Path):
    scene, labels = Store(box_scene.parent).load("box-scene")
    view = build_scene_view("k", scene, Labels(labels.objects, (), labels.status))
    layers = SceneLayers(server.scene)
    layers.draw(view)
    assert layers.node("arrows") is None
    assert server.scene.get_handle_by_name("/scene/arrows") is None
    layers.clear()
    assert server.scene.get_handle_by_name("/scene/points") is None
