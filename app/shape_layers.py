"""The 3D-shape layers of one tab: voxels as batched cubes (one scene node per layer, not one
per voxel), grasp areas as highlighted voxels, PCA axes as arrows labelled with the wrist angle,
the top grasps as small two-finger grippers (line segments, app.grasp_view) and as rectangles on
an RGB image the panel shows (``grasp_image``).

Which source (labels or prediction) and which object (one, or all) is shown is part of the
tab's ShapeLayerState; changing it redraws from the cached ShapeViewData (no recomputation).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
import viser

from .grasp_view import draw_grasp_rectangles, gripper_lines
from .palette import object_color
from .shape_view import SOURCES, ObjectShapeView, ShapeViewData

ROOT = "/shape"
SHAPE_LAYERS: tuple[str, ...] = ("partial", "completed", "areas", "axes", "rectangles", "gripper")
LAYER_LABELS = {"partial": "Partial-view voxels", "completed": "Completed voxels",
                "areas": "Grasp areas", "axes": "PCA axes",
                "rectangles": "Grasp rectangles (image)", "gripper": "Gripper at top grasps"}
GRIPPER_LINE_M = 0.002  # drawn line thickness
ALL = 0  # object selection: every object
VOXEL_FILL = 0.9  # cubes slightly smaller than a voxel, so neighbours stay distinguishable
# grasp-area cubes larger than a voxel: the area lies on the completed shape's surface, and
# cubes of the same size were hidden inside it when both layers were on
AREA_FILL = 1.3
_CUBE = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass
class ShapeLayerState:
    partial: bool = False
    completed: bool = False
    areas: bool = False
    axes: bool = False
    rectangles: bool = False
    gripper: bool = False
    source: str = "prediction"
    object_id: int = ALL

    def any_on(self) -> bool:
        return any(getattr(self, name) for name in SHAPE_LAYERS)


def probability_colors(prob: np.ndarray, low: tuple[int, int, int],
                       high: tuple[int, int, int]) -> np.ndarray:
    """(N, 3) uint8: ``low`` at probability 0.5 (the threshold) to ``high`` at 1."""
    t = np.clip((np.asarray(prob, np.float32) - 0.5) / 0.5, 0.0, 1.0)[:, None]
    return np.round(np.asarray(low) * (1 - t) + np.asarray(high) * t).astype(np.uint8)


# colour ramps, low → high probability
RAMPS = {"completed": ((255, 236, 150), (225, 60, 20)), "areas": ((90, 225, 50), (0, 130, 0))}


def layer_instances(objects: tuple[ObjectShapeView, ...], layer: str, object_id: int = ALL
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions (N, 3), scales (N,), colours (N, 3) uint8) of the voxel layer ``layer`` over
    the chosen objects. Observed voxels take the object's colour; completed and area voxels
    a ramp by probability."""
    pos, scale, color = [], [], []
    for obj in objects:
        if object_id != ALL and obj.object_id != object_id:
            continue
        vox = getattr(obj, "area" if layer == "areas" else layer)
        if vox is None or not len(vox.centers):
            continue
        pos.append(vox.centers)
        fill = AREA_FILL if layer == "areas" else VOXEL_FILL
        scale.append(np.full(len(vox.centers), vox.pitch * fill, np.float32))
        if layer == "partial":
            color.append(np.tile(np.array(object_color(obj.object_id), np.uint8), (len(vox.centers), 1)))
        else:
            color.append(probability_colors(vox.prob, *RAMPS[layer]))
    if not pos:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros((0, 3), np.uint8)
    return np.concatenate(pos), np.concatenate(scale), np.concatenate(color)


def axis_arrows(objects: tuple[ObjectShapeView, ...], object_id: int = ALL
                ) -> tuple[np.ndarray, np.ndarray, list[tuple[int, np.ndarray, str]]]:
    """(arrows (3·K, 2, 3), colours (3·K, 3), labels [(object id, position, text)])."""
    colors_xyz = np.array([(230, 40, 40), (40, 170, 40), (40, 80, 230)], np.uint8)
    arrows, colors, labels = [], [], []
    for obj in objects:
        if obj.axes is None or (object_id != ALL and obj.object_id != object_id):
            continue
        c = obj.axes.center
        for k in range(3):
            arrows.append([c, c + obj.axes.vectors[k]])
            colors.append(colors_xyz[k])
        labels.append((obj.object_id, c + obj.axes.vectors[0], obj.axes.label))
    if not arrows:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 3), np.uint8), []
    return np.asarray(arrows, np.float32), np.asarray(colors, np.uint8), labels


class ShapeLayers:
    def __init__(self, scene: viser.SceneApi, state: ShapeLayerState | None = None) -> None:
        self._scene = scene
        self.state = state or ShapeLayerState()
        self._nodes: dict[str, viser.SceneNodeHandle] = {}
        self.view: ShapeViewData | None = None
        self.grasp_image: np.ndarray | None = None  # RGB with the chosen grasps' rectangles

    def draw(self, view: ShapeViewData) -> None:
        """Replace the drawn shapes by ``view`` for the current source and object."""
        self.clear()
        self.view = view
        st = self.state
        objects = view.objects.get(st.source, ())
        for layer in ("partial", "completed", "areas"):
            pos, scale, color = layer_instances(objects, layer, st.object_id)
            if not len(pos):
                continue
            self._nodes[layer] = self._scene.add_batched_meshes_simple(
                f"{ROOT}/{layer}", _CUBE.vertices, _CUBE.faces,
                batched_wxyzs=np.tile(_IDENTITY, (len(pos), 1)), batched_positions=pos,
                batched_scales=scale, batched_colors=color, lod="off",
                cast_shadow=False, receive_shadow=False, visible=getattr(st, layer))
        arrows, colors, labels = axis_arrows(objects, st.object_id)
        if len(arrows):
            size = float(np.median(np.linalg.norm(arrows[:, 1] - arrows[:, 0], axis=1)))
            node = self._scene.add_arrows(f"{ROOT}/axes", arrows, colors,
                                          shaft_radius=0.04 * size, head_radius=0.1 * size,
                                          head_length=0.25 * size, visible=st.axes)
            for object_id, position, text in labels:
                self._scene.add_label(f"{ROOT}/axes/label-{object_id}", text,
                                      position=tuple(position),
                                      font_screen_scale=0.8)
            self._nodes["axes"] = node
        grasps = view.grasps.get(st.source, ())
        segments, seg_colors = gripper_lines(grasps, st.object_id)
        if len(segments):
            self._nodes["gripper"] = self._scene.add_line_segments(
                f"{ROOT}/gripper", segments, seg_colors, thickness=GRIPPER_LINE_M,
                visible=st.gripper)
        if view.rgb is not None:
            self.grasp_image = draw_grasp_rectangles(view.rgb, grasps, st.object_id)

    def redraw(self) -> None:
        if self.view is not None:
            self.draw(self.view)

    def clear(self) -> None:
        for handle in self._nodes.values():
            handle.remove()
        self._nodes.clear()
        self.view = None
        self.grasp_image = None

    def set_visible(self, layer: str, visible: bool) -> None:
        if layer not in SHAPE_LAYERS:
            raise ValueError(f"unknown 3D layer {layer!r}; one of {', '.join(SHAPE_LAYERS)}")
        setattr(self.state, layer, visible)
        node = self._nodes.get(layer)
        if node is not None:
            node.visible = visible

    def set_source(self, source: str) -> None:
        if source not in SOURCES:
            raise ValueError(f"unknown source {source!r}; one of {', '.join(SOURCES)}")
        self.state.source = source
        self.redraw()

    def set_object(self, object_id: int) -> None:
        self.state.object_id = int(object_id)
        self.redraw()

    def node(self, layer: str) -> viser.SceneNodeHandle | None:
        return self._nodes.get(layer)
