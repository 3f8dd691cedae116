"""The 3D layers of the scene view: copies a SceneViewData into viser scene nodes.

One ``SceneLayers`` per browser tab (it draws into that client's ``client.scene``), so each tab
has its own scene and its own layer toggles. Toggling a layer flips ``.visible`` on the nodes
already sent; only a scene switch or a colour-mode change sends data again.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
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
        self._labels: dict[int, viser.LabelHandle] = {}  # object id → its label node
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
        """Draw what the labels decide (boxes, object labels, arrows). After an edit the point
        cloud and frustum stay, and nodes already sent are updated in place (creating a viser
        node costs milliseconds; assigning its properties does not)."""
        s, st = self._scene, self.state
        boxes = self._nodes.get("boxes")
        if not len(view.box_segments):
            self._drop("boxes")
        elif boxes is not None:
            boxes.points, boxes.colors = view.box_segments, view.box_colors  # type: ignore[attr-defined]
        else:
            self._nodes["boxes"] = s.add_line_segments(
                f"{ROOT}/boxes", view.box_segments, view.box_colors, thickness=2.0,
                thickness_units="screen", visible=st.boxes)
        if "labels" not in self._nodes:
            self._nodes["labels"] = s.add_frame(f"{ROOT}/labels", show_axes=False,
                                                visible=st.labels)
            self._labels = {}
        shown = {obj.id: obj for obj in view.objects if obj.centroid is not None}
        for obj_id in [i for i in self._labels if i not in shown]:
            self._labels.pop(obj_id).remove()
        for obj in shown.values():  # labels are drawn over everything (no depth test)
            label = self._labels.get(obj.id)
            if label is None:
                self._labels[obj.id] = s.add_label(
                    f"{ROOT}/labels/{obj.id}", obj.label, position=obj.centroid,
                    anchor="center-left", font_screen_scale=0.9)
            else:
                if label.text != obj.label:
                    label.text = obj.label
                if not np.allclose(label.position, obj.centroid):
                    label.position = obj.centroid
        arrows = self._nodes.get("arrows")
        a = view.arrow_style
        if not len(view.arrows):
            self._drop("arrows")
        elif arrows is not None:
            arrows.points, arrows.colors = view.arrows, view.arrow_colors  # type: ignore[attr-defined]
            arrows.shaft_radius, arrows.head_radius = a.shaft_radius, a.head_radius  # type: ignore[attr-defined]
            arrows.head_length = a.head_length  # type: ignore[attr-defined]
        else:
            self._nodes["arrows"] = s.add_arrows(
                f"{ROOT}/arrows", view.arrows, view.arrow_colors, shaft_radius=a.shaft_radius,
                head_radius=a.head_radius, head_length=a.head_length, visible=st.arrows)
        self._view = view

    def _drop(self, layer: str) -> None:
        node = self._nodes.pop(layer, None)
        if node is not None:
            node.remove()

    def clear(self) -> None:
        """Remove every node of the drawn scene."""
        for handle in self._nodes.values():
            handle.remove()
        self._nodes.clear()
        self._labels = {}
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
