"""The 3D layers of the scene view: copies a SceneViewData into viser scene nodes.

One ``SceneLayers`` per browser tab (it draws into that client's ``client.scene``), so each tab
has its own scene and its own layer toggles. Toggling a layer flips ``.visible`` on the nodes
already sent; only a scene switch or a colour-mode change sends data again.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import viser

from .scene_view import SceneViewData

ColorMode = Literal["rgb", "instances"]
COLOR_MODES: tuple[ColorMode, ...] = ("rgb", "instances")
ROOT = "/scene"


@dataclass
class LayerState:
    """Which layers a tab shows, and how the point cloud is coloured."""

    points: bool = True
    frustum: bool = True
    boxes: bool = True
    labels: bool = True
    arrows: bool = True
    color_mode: ColorMode = "rgb"


LAYERS: tuple[str, ...] = ("points", "frustum", "boxes", "labels", "arrows")
"""The layer toggles, each a bool field of LayerState and one scene node."""


class SceneLayers:
    def __init__(self, scene: viser.SceneApi, state: LayerState | None = None) -> None:
        self._scene = scene
        self.state = state or LayerState()
        self._nodes: dict[str, viser.SceneNodeHandle] = {}
        self._view: SceneViewData | None = None

    @property
    def view(self) -> SceneViewData | None:
        return self._view

    def draw(self, view: SceneViewData) -> None:
        """Replace the drawn scene by ``view`` (call inside ``client.atomic()``)."""
        self.clear()
        s, st = self._scene, self.state
        cloud = view.cloud
        self._nodes["points"] = s.add_point_cloud(
            f"{ROOT}/points", cloud.local_points, self._cloud_colors(view),
            point_size=cloud.point_size, point_shading="flat", position=cloud.origin,
            visible=st.points)
        f = view.frustum
        self._nodes["frustum"] = s.add_camera_frustum(
            f"{ROOT}/frustum", fov=f.fov, aspect=f.aspect, scale=f.scale, image=f.image,
            format="jpeg", jpeg_quality=80, wxyz=f.wxyz, position=f.position,
            color=(90, 90, 90), thickness=2.0, thickness_units="screen", visible=st.frustum)
        self.draw_labels(view)

    def draw_labels(self, view: SceneViewData) -> None:
        """Redraw only what the labels decide (boxes, object labels, arrows): after an edit the
        point cloud and frustum stay as they are."""
        s, st = self._scene, self.state
        for layer in ("boxes", "labels", "arrows"):
            node = self._nodes.pop(layer, None)
            if node is not None:
                node.remove()
        if len(view.box_segments):
            self._nodes["boxes"] = s.add_line_segments(
                f"{ROOT}/boxes", view.box_segments, view.box_colors, thickness=2.0,
                thickness_units="screen", visible=st.boxes)
        self._nodes["labels"] = s.add_frame(f"{ROOT}/labels", show_axes=False,
                                            visible=st.labels)
        for obj in view.objects:  # labels are drawn over everything (no depth test)
            if obj.centroid is not None:
                s.add_label(f"{ROOT}/labels/{obj.id}", obj.label, position=obj.centroid,
                            anchor="center-left", font_screen_scale=0.9)
        if len(view.arrows):
            a = view.arrow_style
            self._nodes["arrows"] = s.add_arrows(
                f"{ROOT}/arrows", view.arrows, view.arrow_colors, shaft_radius=a.shaft_radius,
                head_radius=a.head_radius, head_length=a.head_length, visible=st.arrows)
        self._view = view

    def clear(self) -> None:
        """Remove every node of the drawn scene."""
        for handle in self._nodes.values():
            handle.remove()
        self._nodes.clear()
        self._view = None

    def set_visible(self, layer: str, visible: bool) -> None:
        if layer not in LAYERS:
            raise ValueError(f"unknown layer {layer!r}; one of {', '.join(LAYERS)}")
        setattr(self.state, layer, visible)
        node = self._nodes.get(layer)
        if node is not None:
            node.visible = visible

    def set_color_mode(self, mode: ColorMode) -> None:
        """Recolour the point cloud (sends the colours only, not the points)."""
        if mode not in COLOR_MODES:
            raise ValueError(f"unknown colour mode {mode!r}; one of {', '.join(COLOR_MODES)}")
        self.state.color_mode = mode
        node = self._nodes.get("points")
        if node is not None and self._view is not None:
            node.colors = self._cloud_colors(self._view)  # type: ignore[attr-defined]

    def node(self, layer: str) -> viser.SceneNodeHandle | None:
        """The scene node of ``layer`` (None when the scene has nothing to draw there)."""
        return self._nodes.get(layer)

    def _cloud_colors(self, view: SceneViewData):
        cloud = view.cloud
        return cloud.rgb_colors if self.state.color_mode == "rgb" else cloud.instance_colors
