"""REGRAD v2 (Zhang et al., RA-L 2022): import, one native scene per camera view.

Layout of a split folder (shared/reference/datasets.md)::

    <split>/RGBImages/<scene>_<view>.jpg|png
    <split>/DepthImages/<scene>_<view>.png          uint16, millimetres
    <split>/SegmentationImages/<scene>_<view>.png   pixel = obj_id, table = 255, background = 0
    <split>/mrts.json      {scene: {view: {"<name>-<k>": [parent names]}}}  (or {scene: {...}})
    <split>/objects.json   {scene: {view: [{model_name, category, obj_id, bbox, ...}]}}

Image names may also be ``<scene>-<view>.*`` or ``<scene>/<view>.*``. The object with
``obj_id = 10·k + 1`` is native object ``k`` (its name in mrts.json is ``<model_name>-<k>``); its
box is taken as 0-based inclusive ``[x1, y1, x2, y2]``, as the reference VOC code reads it;
objects whose box is null are not visible in that view and are left out with their relations.
The camera is REGRAD's fixed one; the world frame comes from the table pixels of the
segmentation (z up, table at z = 0).
"""
from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from ..errors import FormatError, RelationError
from ..geometry import depth_to_points_camera
from ..labels import LabeledObject, Labels, Relation
from ..native_format import SCENE_SCHEMA
from ..relation_graph import RelationGraph
from ..scene import Camera
from .output import prepare_out, scene_target, write_scene_folder
from .report import ImportReport
from .table_frame import fit_plane, pose_from_plane

WIDTH, HEIGHT = 1280, 960
FOCAL, CX, CY = 1791.384, 640.0, 480.0
TABLE, BACKGROUND = 255, 0
MIN_TABLE_PIXELS = 200
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
Progress = Callable[[Iterable, int], Iterable]


class _Skip(Exception):
    def __init__(self, path: Path, line: int, message: str) -> None:
        self.path, self.line = path, line
        super().__init__(message)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(path, "file", "an existing file (it is missing)") from None
    except UnicodeDecodeError:
        raise FormatError(path, "file", "UTF-8 JSON text") from None
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"line {exc.lineno}", f"valid JSON ({exc.msg})") from None


def regrad_camera(width: int, height: int) -> np.ndarray:
    """REGRAD's intrinsics, scaled when the images were resized from 1280×960."""
    sx, sy = width / WIDTH, height / HEIGHT
    return np.array([[FOCAL * sx, 0.0, CX * sx], [0.0, FOCAL * sy, CY * sy], [0.0, 0.0, 1.0]])


def _find_image(folder: Path, scene: str, view: str) -> Path | None:
    for stem in (f"{scene}_{view}", f"{scene}-{view}", f"{scene}/{view}"):
        for ext in IMAGE_EXTENSIONS:
            path = folder / f"{stem}{ext}"
            if path.is_file():
                return path
    return None


def _open(path: Path) -> Image.Image:
    try:
        img = Image.open(path)
        img.load()
        return img
    except Exception as exc:  # PIL raises many types for corrupt files
        raise _Skip(path, 0, f"a readable image ({exc})") from None


def _single_channel(path: Path, what: str) -> np.ndarray:
    img = _open(path)
    arr = np.asarray(img)
    if arr.ndim == 3 and arr.shape[2] >= 3 and np.array_equal(arr[..., 0], arr[..., 1]) \
            and np.array_equal(arr[..., 0], arr[..., 2]):
        arr = arr[..., 0]  # a grey image saved as RGB
    if arr.ndim != 2:
        raise _Skip(path, 0, f"a single-channel image ({what}), got mode {img.mode}")
    return arr


def _object_number(name: str, path: Path, where: str) -> int:
    head, sep, tail = str(name).rpartition("-")
    if not sep or not tail.isdigit():
        raise _Skip(path, 0, f"{where}: object names '<model_name>-<k>', got {name!r}")
    return int(tail)


def _view_relations(mrt: Any, path: Path, where: str) -> list[tuple[int, int]]:
    """(child k, parent k) pairs from one mrt dict ``{"<name>-<k>": [parent names]}``."""
    if not isinstance(mrt, dict):
        raise _Skip(path, 0, f"{where}: an object {{\"<name>-<k>\": [parent names]}}")
    pairs = []
    for child, parents in mrt.items():
        if not isinstance(parents, list):
            raise _Skip(path, 0, f"{where}[{child!r}]: a list of parent names")
        c = _object_number(child, path, where)
        pairs += [(c, _object_number(p, path, f"{where}[{child!r}]")) for p in parents]
    return pairs


def _mrt_of_view(mrts: dict, scene: str, view: str, path: Path) -> Any:
    entry = mrts.get(scene)
    if entry is None:
        raise _Skip(path, 0, f"[{scene!r}]: the relations of scene {scene} (missing)")
    if isinstance(entry, dict) and view in entry and isinstance(entry[view], dict):
        return entry[view]  # keyed by scene, then view
    return entry  # one tree for the whole scene


def _labels(objects: list, pairs: list[tuple[int, int]] | None, seg: np.ndarray | None,
            width: int, height: int, path: Path, where: str
            ) -> tuple[list[LabeledObject], list[Relation], np.ndarray | None]:
    if not isinstance(objects, list):
        raise _Skip(path, 0, f"{where}: a list of objects")
    found, by_obj_id, parent_lists = [], {}, []
    instances = np.zeros((height, width), np.uint16) if seg is not None else None
    all_ks = set()
    for j, info in enumerate(objects):
        f = f"{where}[{j}]"
        if not isinstance(info, dict):
            raise _Skip(path, 0, f"{f}: an object with model_name, obj_id, bbox")
        obj_id = info.get("obj_id")
        if isinstance(obj_id, bool) or not isinstance(obj_id, int) or obj_id < 1:
            raise _Skip(path, 0, f"{f}.obj_id: a positive integer (10·k + 1), got {obj_id!r}")
        k = obj_id // 10
        if k in all_ks:
            raise _Skip(path, 0, f"{f}.obj_id: unique objects; k = {k} appears twice")
        all_ks.add(k)
        name = info.get("model_name") or info.get("category")
        if not isinstance(name, str) or not name.strip():
            raise _Skip(path, 0, f"{f}.model_name: a non-empty string")
        parent_lists.append((k, info.get("parent_list") or []))
        bbox = info.get("bbox")
        if bbox is None:
            continue  # not visible from this view
        if (not isinstance(bbox, list) or len(bbox) != 4
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in bbox)):
            raise _Skip(path, 0, f"{f}.bbox: [x1, y1, x2, y2] or null, got {bbox!r}")
        x1, y1 = max(int(round(bbox[0])), 0), max(int(round(bbox[1])), 0)
        x2, y2 = min(int(round(bbox[2])) + 1, width), min(int(round(bbox[3])) + 1, height)
        if not (x1 < x2 and y1 < y2):
            raise _Skip(path, 0, f"{f}.bbox: a box inside the {width}×{height} image, got {bbox}")
        instance = None
        if seg is not None:
            mask = seg == obj_id
            if mask.any():
                instances[mask] = k
                instance = k
        found.append(LabeledObject(k, name.strip(), (x1, y1, x2, y2), instance))
        by_obj_id[obj_id] = k
    if pairs is None:  # no mrts entry: the per-object parent_list (obj ids) says the same
        pairs = [(k, int(p) // 10) for k, plist in parent_lists for p in plist
                 if isinstance(p, int) and not isinstance(p, bool)]
    visible = {o.id for o in found}
    relations = []
    for child, parent in pairs:
        for i in (child, parent):
            if i not in all_ks:
                raise _Skip(path, 0, f"{where}: relations between listed objects; object {i} "
                                     "is not in objects.json")
        if child in visible and parent in visible:
            relations.append(Relation(child, parent))
    try:
        RelationGraph(sorted(visible), relations)
    except RelationError as exc:
        raise _Skip(path, 0, f"{where}: an acyclic relation tree ({exc})") from None
    return found, list(dict.fromkeys(relations)), instances


def table_pose(depth_mm: np.ndarray, seg: np.ndarray | None, K: np.ndarray) -> np.ndarray | None:
    """T_world_camera from the depth of the table pixels, or None when too few are seen."""
    if seg is None:
        return None
    h, w = depth_mm.shape
    depth = np.where(seg == TABLE, depth_mm, 0).astype(np.float32) * np.float32(0.001)
    points, _ = depth_to_points_camera(depth, Camera(w, h, K, np.eye(4)), stride=2)
    if len(points) < MIN_TABLE_PIXELS:
        return None
    return pose_from_plane(fit_plane(points), points)


def import_regrad(src: Path, out: Path, progress: Progress | None = None) -> ImportReport:
    """Convert every (scene, view) of a REGRAD v2 split folder ``src`` into ``out``. Raises
    FormatError when ``src`` is not such a folder."""
    src, report = Path(src), ImportReport()
    for sub in ("RGBImages", "DepthImages"):
        if not (src / sub).is_dir():
            raise FormatError(src, sub, "a REGRAD v2 split folder (RGBImages/, DepthImages/, "
                                        "SegmentationImages/, mrts.json, objects.json)")
    objects_path, mrts_path = src / "objects.json", src / "mrts.json"
    objects_all = _read_json(objects_path)
    if not isinstance(objects_all, dict):
        raise FormatError(objects_path, "(top level)", "an object keyed by scene, then view")
    mrts: dict | None = None
    if mrts_path.exists():
        try:
            mrts = _read_json(mrts_path)
        except FormatError as exc:
            report.problem(mrts_path, int(exc.field[5:]) if exc.field.startswith("line ") else 0,
                           f"{exc.expected}; relations are read from each object's parent_list")
        if mrts is not None and not isinstance(mrts, dict):
            report.problem(mrts_path, 0, "an object keyed by scene; relations are read from each "
                                         "object's parent_list")
            mrts = None
    views = []
    for scene, per_view in objects_all.items():
        if not isinstance(per_view, dict):
            report.problem(objects_path, 0, f"[{scene!r}]: an object keyed by view")
            continue
        views += [(str(scene), str(view), objs) for view, objs in per_view.items()]
    out = prepare_out(out)
    items = progress(views, len(views)) if progress else views
    for scene, view, objects in items:
        try:
            _import_view(src, out, scene, view, objects, mrts, report)
        except _Skip as exc:
            report.problem(exc.path, exc.line, str(exc))
    return report


def _import_view(src: Path, out: Path, scene: str, view: str, objects: list, mrts: dict | None,
                 report: ImportReport) -> None:
    scene_id = f"{scene}-{view}"
    where = f"[{scene!r}][{view!r}]"
    target, why = scene_target(out, scene_id)
    if target is None:
        raise _Skip(src / "objects.json", 0, f"{where}: {why}")
    rgb_path = _find_image(src / "RGBImages", scene, view)
    depth_path = _find_image(src / "DepthImages", scene, view)
    for sub, p in (("RGBImages", rgb_path), ("DepthImages", depth_path)):
        if p is None:
            raise _Skip(src / sub, 0, f"an image {scene}_{view}.png or .jpg for {where} (missing)")
    width, height = _open(rgb_path).size
    depth = _single_channel(depth_path, "depth in millimetres")
    if depth.dtype != np.uint16 and depth.dtype != np.int32:
        raise _Skip(depth_path, 0, f"a 16-bit depth image in millimetres, got {depth.dtype}")
    if depth.shape != (height, width):
        raise _Skip(depth_path, 0, f"the size of {rgb_path.name} ({width}×{height})")
    depth = depth.astype(np.uint16)
    seg_path = _find_image(src / "SegmentationImages", scene, view)
    seg = None
    if seg_path is not None:
        seg = _single_channel(seg_path, "object ids")
        if seg.shape != (height, width):
            raise _Skip(seg_path, 0, f"the size of {rgb_path.name} ({width}×{height})")
    else:
        report.warn(src / "SegmentationImages", 0, f"no segmentation for {where}: no masks, "
                                                   "and the camera is the world frame")
    pairs = None
    if mrts is not None:
        pairs = _view_relations(_mrt_of_view(mrts, scene, view, src / "mrts.json"),
                                src / "mrts.json", f"[{scene!r}]")
    found, relations, instances = _labels(objects, pairs, seg, width, height,
                                          src / "objects.json", where)
    K = regrad_camera(width, height)
    T = table_pose(depth, seg, K)
    if T is None:
        T = np.eye(4)
        if seg is not None:
            report.warn(seg_path, 0, f"too few table pixels (value {TABLE}) with depth: "
                                     "the camera is the world frame")
    if (width, height) != (WIDTH, HEIGHT):
        report.warn(rgb_path, 0, f"{width}×{height}, not REGRAD's {WIDTH}×{HEIGHT}: intrinsics scaled")
    has_masks = instances is not None and any(o.instance is not None for o in found)
    data = {
        "schema": SCENE_SCHEMA, "id": scene_id, "source": "regrad",
        "camera": {"width": width, "height": height, "K": K.tolist(), "T_world_camera": T.tolist(),
                   "depth_unit_m": 0.001},
        "generator": {},
        "provenance": {"dataset": "regrad", "split": src.name, "scene": scene, "view": view,
                       "objects": [{k: o.get(k) for k in ("model_name", "category", "obj_id",
                                                          "6D_pose", "scale")}
                                   for o in objects if isinstance(o, dict)]},
        "objects": [],
    }
    labels = Labels(tuple(found), tuple(relations), "labeled" if found else "unlabeled")
    try:
        write_scene_folder(target, data, labels, rgb_path, depth,  # the photo kept as it is
                           instances if has_masks else None)
    except FormatError as exc:
        raise _Skip(src / "objects.json", 0, f"{where}: cannot be converted: {exc}") from None
    report.written.append(scene_id)
