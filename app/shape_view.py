"""What the 3D-shape layers draw for one scene: voxels, grasp areas and PCA axes per object,
from the labels (ground truth) and from the shape models (prediction). Plain arrays only; the
viser side is app.shape_layers.

Labels: the observed voxels, the true solid (sim.shape_truth, synthetic scenes only), the
finger-contact region of the labelled simulated grasps, PCA of the true solid.
Prediction: the observed voxels, the completion with its probabilities, the predicted grasp
area, PCA of the completion (models.shape_stage with the bundled checkpoints).
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from annotator import Labels, Scene, Store, depth_to_points_world, object_points
from annotator.voxel_grid import VoxelGrid, VoxelGridError, partial_view_voxels

from .scene_cache import SceneCache

log = logging.getLogger(__name__)

SOURCES = ("labels", "prediction")


@dataclass(frozen=True)
class Voxels:
    """Occupied voxels of one object: world centres, their probability, the voxel edge."""

    centers: np.ndarray  # (N, 3) float32 world
    prob: np.ndarray  # (N,) float32 in [0, 1]
    pitch: float

    @classmethod
    def of(cls, grid: VoxelGrid, occupancy: np.ndarray, prob: np.ndarray | None = None
           ) -> "Voxels":
        idx = np.argwhere(occupancy)
        p = np.ones(len(idx), np.float32) if prob is None else prob[tuple(idx.T)].astype(np.float32)
        return cls(grid.grid_to_world(idx + 0.5).astype(np.float32), p, float(grid.pitch))


@dataclass(frozen=True)
class Axes3D:
    center: np.ndarray  # (3,)
    vectors: np.ndarray  # (3, 3) rows: principal axes scaled by 2·sqrt(eigenvalue)
    label: str  # "wrist 35° (lateral 0° … top 90°)" or "axis ill-defined"


@dataclass
class ObjectShapeView:
    object_id: int
    partial: Voxels | None = None
    completed: Voxels | None = None
    area: Voxels | None = None
    axes: Axes3D | None = None
    grasp_point: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)  # errors and warnings to show


@dataclass(frozen=True)
class ShapeViewData:
    key: str
    objects: dict[str, tuple[ObjectShapeView, ...]]  # by source
    messages: dict[str, str]  # by source: why a whole source is empty ("" when fine)
    grasps: dict[str, tuple] = field(default_factory=dict)  # by source: app.grasp_view.GraspView
    grasp_messages: dict[str, str] = field(default_factory=dict)  # by source, "" when fine
    rgb: np.ndarray | None = None  # the image the grasp rectangles are drawn on


def axes_view(pca, grid_pitch: float) -> Axes3D:
    """Arrows for a models.pca.PrincipalAxes, at least two voxels long."""
    lengths = np.maximum(2.0 * np.sqrt(pca.eigenvalues), 2 * grid_pitch)
    label = ("axis ill-defined" if pca.ill_defined
             else f"wrist {pca.wrist_angle_deg:.0f}° (0° lateral … 90° top)")
    return Axes3D(np.asarray(pca.center), (pca.axes * lengths).T, label)


def _labels_view(scene: Scene, labels: Labels, by_instance: dict[int, np.ndarray]
                 ) -> tuple[list[ObjectShapeView], str]:
    from models.pca import principal_axes

    from .shape_examples import contact_region, grasp_contacts

    try:
        from sim.shape_truth import object_occupancy, scene_object_entry
    except ImportError as exc:  # pybullet missing: still show the observed voxels
        object_occupancy = scene_object_entry = None
        log.warning("no ground-truth shapes: %s", exc)
    out = []
    for obj in labels.objects:
        view = ObjectShapeView(obj.id)
        out.append(view)
        points = by_instance.get(obj.instance) if obj.instance is not None else None
        if points is None:
            view.notes.append("no depth points under the object's mask")
            continue
        try:
            grid, partial = partial_view_voxels(points, scene.camera.T_world_camera)
        except VoxelGridError as exc:
            view.notes.append(str(exc))
            continue
        view.partial = Voxels.of(grid, partial)
        entry = scene_object_entry(scene.objects, obj.instance) if scene_object_entry else None
        if entry is None:
            view.notes.append("no true shape (the scene does not record this object's mesh)")
            continue
        try:
            full = object_occupancy(entry, grid) | partial
        except (KeyError, ValueError) as exc:
            view.notes.append(f"cannot rebuild the object's mesh: {exc}")
            continue
        view.completed = Voxels.of(grid, full)
        contacts = contact_region(full, grid, grasp_contacts(labels, obj.id))
        if contacts.any():
            view.area = Voxels.of(grid, contacts)
            view.grasp_point = view.area.centers.mean(axis=0)
        else:
            view.notes.append("no labelled grasp contacts")
        pca = principal_axes(view.completed.centers)
        view.axes = axes_view(pca, grid.pitch)
    return out, ""


def _prediction_view(scene: Scene, labels: Labels, by_instance: dict[int, np.ndarray],
                     stage, depth_m: np.ndarray) -> tuple[list[ObjectShapeView], str]:
    """``depth_m``: the scene's depth image (a completion that reads the seen-free voxels
    needs it)."""
    if stage is None:
        return [], "no shape model (train one: stacklens train shape)"
    out = []
    for obj in labels.objects:
        points = by_instance.get(obj.instance) if obj.instance is not None else None
        if points is None:
            points = np.zeros((0, 3))
        s = stage.run(obj.id, points, scene.camera.T_world_camera, depth_m, scene.camera.K)
        view = ObjectShapeView(obj.id, notes=[s.error] if s.error else list(s.warnings))
        out.append(view)
        if s.error:
            continue
        view.partial = Voxels.of(s.grid, s.partial)
        completed = s.completed if s.completed.any() else s.partial
        view.completed = Voxels.of(s.grid, completed, s.completed_prob)
        if s.area is not None and s.area.any():
            view.area = Voxels.of(s.grid, s.area, s.area_prob)
        view.grasp_point = s.grasp_point
        if s.axes is not None:
            view.axes = axes_view(s.axes, s.grid.pitch)
    return out, ""


def _grasp_views(scene: Scene, labels: Labels, predictor) -> tuple[dict, dict]:
    """(views by source, messages by source) of the grasp layers: the labelled grasps and the
    grasp network's (``predictor``: a models.grasp_predict.GraspPredictor or None)."""
    from models.geometric import usable_instance_image
    from models.hand_fit import HandGeometry

    from .grasp_view import label_grasp_views, predicted_grasp_views

    views, messages = {}, {}
    depth = scene.depth_m()
    views["labels"] = label_grasp_views(labels, depth, scene.camera)
    messages["labels"] = "" if views["labels"] else "no labelled grasps (stacklens label-grasps)"
    if predictor is None:
        views["prediction"], messages["prediction"] = (), "no grasp network (stacklens train grasps)"
        return views, messages
    boxes = np.array([o.bbox for o in labels.objects], np.float64).reshape(-1, 4)
    instance_ids = [o.instance for o in labels.objects]
    rgb = scene.rgb() if predictor.reads_rgb else None
    pred = predictor.predict(rgb, depth, scene.camera, boxes, labels.object_ids,
                             usable_instance_image(scene, instance_ids), instance_ids,
                             hand=HandGeometry())
    views["prediction"] = predicted_grasp_views(pred.per_object)
    messages["prediction"] = "" if views["prediction"] else "the grasp network found no grasp"
    return views, messages


def build_shape_view(key: str, scene: Scene, labels: Labels, stage=None,
                     grasps=None) -> ShapeViewData:
    """Both sources for every labelled object (the heavy part: run it off the event loop).
    ``grasps``: the grasp network (GraspPredictor) of the predicted grasp layers, or None."""
    try:
        grasp_views, grasp_messages = _grasp_views(scene, labels, grasps)
    except Exception as exc:  # no depth, a bad checkpoint …: the shape layers still work
        log.exception("grasps of %s", key)
        grasp_views = {s: () for s in SOURCES}
        grasp_messages = {s: f"cannot compute grasps: {type(exc).__name__}: {exc}" for s in SOURCES}
    extra = {"grasps": grasp_views, "grasp_messages": grasp_messages, "rgb": scene.rgb()}
    instances = scene.instances()
    if instances is None:
        msg = "the scene has no instance masks: no per-object depth points"
        return ShapeViewData(key, {s: () for s in SOURCES}, {s: msg for s in SOURCES}, **extra)
    depth = scene.depth_m()
    pts, flat = depth_to_points_world(depth, scene.camera)
    by_instance = object_points(pts, flat, instances)
    objects, messages = {}, {}
    for source, build in (("labels", _labels_view), ("prediction", _prediction_view)):
        args = (scene, labels, by_instance) + ((stage, depth) if source == "prediction" else ())
        try:
            views, message = build(*args)
        except Exception as exc:  # a bug in one source must not hide the other
            log.exception("3D %s of %s", source, key)
            views, message = [], f"unexpected error: {type(exc).__name__}: {exc}"
        objects[source], messages[source] = tuple(views), message
    return ShapeViewData(key, objects, messages, **extra)


# -- one cache per scene folder, shared by the tabs ------------------------------------------------
_caches: dict[Path, SceneCache] = {}
_caches_lock = threading.Lock()


def bundled_stage():
    """The shape stage of the bundled checkpoints, or None when there is no completion model."""
    from models.loading import bundled
    from models.shape_stage import ShapeStage

    completion, areas = bundled("completion"), bundled("areas")
    if not completion.exists():
        return None
    return ShapeStage.from_checkpoints(completion, areas if areas.exists() else None)


def bundled_grasp_predictor():
    """The bundled grasp predictor (both networks' maps averaged), or None when a network is
    not there."""
    from models.grasp_predict import DEFAULT_GRASPS, GraspPredictor, bundled_grasp_net
    from models.grasp_nets import ARCHS

    if not all(bundled_grasp_net(arch).exists() for arch in ARCHS):
        return None
    return GraspPredictor.load(DEFAULT_GRASPS)


def shape_cache(store: Store, stage_factory=bundled_stage, capacity: int = 8,
                grasp_factory=bundled_grasp_predictor) -> SceneCache:
    """The 3D-view cache of ``store`` (entries recomputed when the scene's files change)."""
    with _caches_lock:
        cache = _caches.get(store.root)
        if cache is None:
            holder: dict = {}
            lock = threading.Lock()

            def builder(key: str, scene: Scene, labels: Labels) -> ShapeViewData:
                with lock:  # load the models once, in the worker that first needs them
                    if "stage" not in holder:
                        holder["stage"] = stage_factory()
                        holder["grasps"] = grasp_factory()
                return build_shape_view(key, scene, labels, holder["stage"], holder["grasps"])

            cache = _caches[store.root] = SceneCache(store, capacity, builder)
        return cache
