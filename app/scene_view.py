"""What to draw for one scene: plain arrays and texts computed from a Scene and its Labels.

Nothing here sends anything to viser, so every number the browser shows is unit-tested. The
viser side (``scene_layers``, ``scenes_panel``, ``images_panel``) only copies these fields into
scene nodes and GUI elements.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import viser.transforms as vtf

from annotator import (Box3D, Camera, Labels, RelationGraph, Scene, centroid,
                       depth_to_points_world, gravity_aligned_box, object_points)

from .image_views import depth_colormap, draw_overlay, placeholder_image, resize_to_width
from .palette import BACKGROUND, object_color
from .text_views import object_label, order_markdown, scene_info_markdown

STRIDE = 3
"""Point-cloud subsampling: every 3rd pixel in x and y (34 133 points at most for 640×480).
Stride 2 (76 800 points) doubles the browser's work: with software WebGL a switch then takes
0.5–1 s to appear instead of 0.4–0.6 s (the server side stays under 0.2 s either way)."""

NO_DEPTH_IMAGE_TEXT = "no depth (RGB only)"
FRUSTUM_IMAGE_WIDTH = 320
PANEL_IMAGE_WIDTH = 640
CLEARANCE = 0.015
"""Arrows float this fraction of the viewing distance in front of the objects they join."""

# The 12 edges of a box as index pairs into ``Box3D.corners()`` (corner k has bits x, y, z).
BOX_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                      if bin(a ^ b).count("1") == 1])


@dataclass(frozen=True)
class PointCloudView:
    """Points relative to ``origin`` (their middle): viser sends positions as float16, which
    stays millimetre-exact only near zero, so the node is placed at ``origin`` instead."""

    origin: np.ndarray  # (3,) world
    local_points: np.ndarray  # (N, 3) float32, world frame minus ``origin``
    rgb_colors: np.ndarray  # (N, 3) uint8, the captured colours
    instance_colors: np.ndarray  # (N, 3) uint8, each labelled object in its palette colour
    point_size: float  # metres, about the spacing of neighbouring points

    @property
    def world_points(self) -> np.ndarray:
        return self.local_points + self.origin.astype(np.float32)


@dataclass(frozen=True)
class ObjectView:
    id: int
    category: str
    color: tuple[int, int, int]
    order: int  # 1-based place in the manipulation order
    box: Box3D | None  # None when the object has (almost) no depth points
    centroid: np.ndarray | None  # (3,) world, mean of the object's points

    @property
    def label(self) -> str:
        return object_label(self.category, self.id, self.order)


@dataclass(frozen=True)
class FrustumView:
    fov: float  # vertical, radians
    aspect: float  # width / height
    wxyz: np.ndarray  # orientation of the OpenCV camera frame in the world (viser convention)
    position: np.ndarray
    scale: float  # drawn depth of the frustum, metres
    image: np.ndarray  # downscaled RGB shown on the frustum


@dataclass(frozen=True)
class Framing:
    """Initial viewer camera: behind and above the capture camera, looking at the objects."""

    position: np.ndarray
    look_at: np.ndarray
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class ArrowStyle:
    shaft_radius: float
    head_radius: float
    head_length: float


@dataclass(frozen=True)
class SceneViewData:
    """Everything a browser tab needs to show one scene (cached per scene, shared by tabs)."""

    key: str
    scene_id: str
    cloud: PointCloudView
    objects: tuple[ObjectView, ...]
    box_segments: np.ndarray  # (12·K, 2, 3) edges of the K object boxes
    box_colors: np.ndarray  # (12·K, 2, 3) uint8
    arrows: np.ndarray  # (M, 2, 3) child centroid → parent centroid
    arrow_colors: np.ndarray  # (M, 3) uint8, the child's colour
    arrow_style: ArrowStyle
    frustum: FrustumView
    framing: Framing
    size: float  # metres from the capture camera to the objects: scales arrows and margins
    overlay: np.ndarray  # RGB with 2D boxes and order numbers
    depth_image: np.ndarray  # RGB depth colour map
    info_markdown: str
    order_markdown: str


def build_scene_view(key: str, scene: Scene, labels: Labels, stride: int = STRIDE
                     ) -> SceneViewData:
    """Load the scene's images and compute everything to draw. Raises FormatError for bad
    image files (the only errors a valid Scene/Labels pair can still raise)."""
    rgb = scene.rgb()
    # RGB-only scenes (VMRD): no points and no 3D boxes; the image and texts say why
    depth_raw = (scene.depth_mm() if scene.has_depth
                 else np.zeros((scene.camera.height, scene.camera.width), np.uint16))
    instances = scene.instances()
    depth_m = depth_raw.astype(np.float32) * np.float32(scene.camera.depth_unit_m)
    graph = RelationGraph.from_labels(labels)
    order = graph.order_index()

    points, flat = depth_to_points_world(depth_m, scene.camera, stride)
    cloud = point_cloud(points, flat, rgb, instances, labels, scene.camera, depth_m, stride)
    objects = object_views(points, flat, instances, labels, order)
    framing = framing_for(scene.camera, objects, points)
    eye = scene.camera.T_world_camera[:3, 3]
    size = float(np.linalg.norm(framing.look_at - eye))
    segments, segment_colors = box_line_segments(objects, margin=0.005 * size)
    arrows, arrow_colors = relation_arrows(labels, objects, scene.camera, CLEARANCE * size)
    return SceneViewData(
        key=key,
        scene_id=scene.id,
        cloud=cloud,
        objects=objects,
        box_segments=segments,
        box_colors=segment_colors,
        arrows=arrows,
        arrow_colors=arrow_colors,
        arrow_style=arrow_style(arrows, size),
        frustum=frustum_view(scene.camera, resize_to_width(rgb, FRUSTUM_IMAGE_WIDTH), 0.1 * size),
        framing=framing,
        size=size,
        overlay=resize_to_width(draw_overlay(rgb, labels, order), PANEL_IMAGE_WIDTH),
        depth_image=(resize_to_width(depth_colormap(depth_raw), PANEL_IMAGE_WIDTH)
                     if scene.has_depth else placeholder_image(text=NO_DEPTH_IMAGE_TEXT)),
        info_markdown=scene_info_markdown(key, scene, labels),
        order_markdown=order_markdown(labels, graph),
    )


def point_cloud(points: np.ndarray, flat: np.ndarray, rgb: np.ndarray,
                instances: np.ndarray | None, labels: Labels, camera: Camera,
                depth_m: np.ndarray, stride: int) -> PointCloudView:
    """Colours for back-projected points (``flat`` indexes the full-resolution images)."""
    rgb_colors = np.ascontiguousarray(rgb.reshape(-1, 3)[flat])
    instance_colors = np.empty_like(rgb_colors)
    instance_colors[:] = BACKGROUND
    if instances is not None and len(flat):
        ids = instances.reshape(-1)[flat]
        lut = np.tile(np.array(BACKGROUND, np.uint8), (int(ids.max()) + 1, 1))
        for obj in labels.objects:
            if obj.instance is not None and obj.instance < len(lut):
                lut[obj.instance] = object_color(obj.id)
        instance_colors = lut[ids]
    valid = depth_m > 0
    typical_depth = float(np.median(depth_m[valid])) if valid.any() else 1.0
    point_size = 1.5 * stride * typical_depth / float(camera.K[0, 0])
    origin = np.median(points, axis=0).astype(np.float64) if len(points) else np.zeros(3)
    local = (points - origin).astype(np.float32)
    return PointCloudView(origin, local, rgb_colors, instance_colors, point_size)


def object_views(points: np.ndarray, flat: np.ndarray, instances: np.ndarray | None,
                 labels: Labels, order: Mapping[int, int]) -> tuple[ObjectView, ...]:
    """Per labelled object: colour, order, 3D box and centroid from its instance's points."""
    by_instance = object_points(points, flat, instances) if instances is not None else {}
    views = []
    for obj in labels.objects:
        pts = by_instance.get(obj.instance) if obj.instance is not None else None
        box = gravity_aligned_box(pts) if pts is not None else None
        views.append(ObjectView(obj.id, obj.category, object_color(obj.id), order[obj.id], box,
                                centroid(pts) if box is not None else None))
    return tuple(views)


def box_line_segments(objects: tuple[ObjectView, ...], margin: float = 0.0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The 12 edges of every object box as (12·K, 2, 3) segments with per-vertex colours. Boxes
    grow by ``margin`` on every side so the object's own points do not hide their edges."""
    segs, colors = [], []
    for obj in objects:
        if obj.box is None:
            continue
        box = Box3D(obj.box.center, obj.box.extents + 2 * margin, obj.box.rotation)
        segs.append(box.corners()[BOX_EDGES])
        colors.append(np.broadcast_to(np.array(obj.color, np.uint8), (len(BOX_EDGES), 2, 3)))
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segs).astype(np.float32), np.concatenate(colors)


def relation_arrows(labels: Labels, objects: tuple[ObjectView, ...],
                    camera: Camera | None = None, clearance: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """One arrow per relation, from the child's centroid to the parent's (the child rests on
    the parent), coloured like the child. Relations with an object lacking 3D points are left
    out.

    A straight line between the centroids of stacked objects runs through the child, whose
    points hide it. With ``camera``, both ends slide along their sight lines toward the camera
    until the arrow lies ``clearance`` metres in front of the two objects' boxes: seen from the
    capture camera it still joins the two centroids, and nothing of the pair covers it."""
    by_id = {o.id: o for o in objects}
    pairs, colors = [], []
    for rel in labels.relations:
        child, parent = by_id.get(rel.child), by_id.get(rel.parent)
        if child is None or parent is None or child.centroid is None or parent.centroid is None:
            continue
        ends = np.stack([child.centroid, parent.centroid])
        if camera is not None:
            ends = in_front_of(ends, [child.box, parent.box], camera, clearance)
        pairs.append(ends)
        colors.append(child.color)
    if not pairs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 3), np.uint8)
    return np.asarray(pairs, np.float32), np.asarray(colors, np.uint8)


def in_front_of(points: np.ndarray, boxes: list[Box3D | None], camera: Camera,
                clearance: float) -> np.ndarray:
    """``points`` (N, 3, world) moved along their camera rays to the camera depth ``clearance``
    in front of the nearest corner of ``boxes`` (points already nearer stay put)."""
    T = np.asarray(camera.T_world_camera, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    corners = [b.corners() for b in boxes if b is not None]
    if not corners:
        return np.asarray(points, dtype=np.float64)
    near = float(((np.concatenate(corners) - t) @ R)[:, 2].min()) - clearance
    near = max(near, 1e-3)  # never behind the camera
    cam = (np.asarray(points, dtype=np.float64) - t) @ R  # world → camera coordinates
    z = cam[:, 2:3]
    scale = np.where(z > near, near / np.maximum(z, 1e-9), 1.0)
    return (cam * scale) @ R.T + t


def arrow_style(arrows: np.ndarray, size: float) -> ArrowStyle:
    """Arrow thickness proportional to the viewing distance ``size``; the head never takes more
    than 40 % of the shortest arrow."""
    shaft = 0.008 * size
    head_length = 0.035 * size
    if len(arrows):
        shortest = float(np.linalg.norm(arrows[:, 1] - arrows[:, 0], axis=1).min())
        head_length = max(min(head_length, 0.4 * shortest), 1e-4)
    return ArrowStyle(shaft, 2.5 * shaft, head_length)


def frustum_view(camera: Camera, image: np.ndarray, scale: float) -> FrustumView:
    """Frustum pose at ``T_world_camera``. viser frustums use the OpenCV camera frame (+z
    forward, +x right, +y down), the same as the native format, so the rotation is used as is."""
    T = np.asarray(camera.T_world_camera, dtype=np.float64)
    fov = 2.0 * float(np.arctan2(camera.height / 2.0, camera.K[1, 1]))
    wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz
    return FrustumView(fov, camera.width / camera.height, np.asarray(wxyz), T[:3, 3].copy(),
                       scale, image)


def framing_for(camera: Camera, objects: tuple[ObjectView, ...], points: np.ndarray,
                azimuth_deg: float = 28.0, elevation_deg: float = 50.0) -> Framing:
    """A viewer camera aimed at the middle of the objects (of all points when no object has 3D
    points), turned ``azimuth_deg`` around the vertical from the capture camera's side and
    looking down ``elevation_deg``, close enough that the objects fill the view."""
    boxes = [o.box for o in objects if o.box is not None]
    eye = np.asarray(camera.T_world_camera[:3, 3], dtype=np.float64)
    capture_distance = max(float(np.linalg.norm(eye)), 1e-3)
    if boxes:
        corners = np.concatenate([b.corners() for b in boxes])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        target = (lo + hi) / 2
        capture_distance = max(float(np.linalg.norm(eye - target)), 1e-3)
        distance = float(np.clip(2.4 * np.linalg.norm(hi - lo), 0.3 * capture_distance,
                                 1.5 * capture_distance))
    elif len(points):
        target = np.median(points, axis=0).astype(np.float64)
        distance = float(np.linalg.norm(eye - target))
    else:
        target = eye + camera.T_world_camera[:3, 2]  # 1 m in front of the capture camera
        distance = 1.0
    back = eye - target
    heading = np.arctan2(back[1], back[0]) + np.deg2rad(azimuth_deg)
    elevation = np.deg2rad(elevation_deg)
    direction = np.array([np.cos(heading) * np.cos(elevation),
                          np.sin(heading) * np.cos(elevation), np.sin(elevation)])
    return Framing(target + distance * direction, np.asarray(target, dtype=np.float64))

def same_viewpoint(a: FrustumView, b: FrustumView, tolerance: float = 0.01) -> bool:
    """Whether two scenes were captured from (nearly) the same camera pose: switching between
    them keeps the user's view instead of re-framing it."""
    return bool(np.allclose(a.position, b.position, atol=tolerance)
                and abs(float(np.dot(a.wxyz, b.wxyz))) > 1 - tolerance)
