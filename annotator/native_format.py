"""Native scene format v1: read, validate and write ``scene.json`` and ``labels.json``.

Readers check every field and raise :class:`FormatError` naming the file and the field;
writers replace files atomically. See ARCHITECTURE.md for the format.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import write_json_atomic
from .errors import FormatError, RelationError
from .images import write_png_atomic
from .labels import STATUSES, Grasp, LabeledObject, Labels, Relation
from .relation_graph import RelationGraph
from .scene import DEFAULT_IMAGES, IMAGE_NAMES, Camera, Scene, resolve_inside

SCENE_SCHEMA = "stacklens.scene/1"
LABELS_SCHEMA = "stacklens.labels/1"
SCENE_FILE = "scene.json"
LABELS_FILE = "labels.json"
SOURCES = ("synthetic", "vmrd", "regrad", "capture")


def read_json(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FormatError(path, "file", "an existing file (it is missing)") from None
    except UnicodeDecodeError:
        raise FormatError(path, "file", "UTF-8 JSON text") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"line {exc.lineno}", f"valid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise FormatError(path, "(top level)", "a JSON object")
    return data


def _check_schema(path: Path, data: dict, expected: str) -> None:
    schema = data.get("schema")
    if schema == expected:
        return
    kind = expected.rsplit("/", 1)[0]
    if isinstance(schema, str) and schema.startswith(kind + "/"):
        raise FormatError(path, "schema", f"{expected!r} (this StackLens reads version 1; "
                                          f"the file says {schema!r})")
    raise FormatError(path, "schema", f"{expected!r}, got {schema!r}")


def _matrix(path: Path, field: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != shape or not np.all(np.isfinite(arr)):
        raise FormatError(path, field, f"a {shape[0]}×{shape[1]} matrix of finite numbers")
    return arr


def _int(path: Path, field: str, value: Any, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise FormatError(path, field, f"an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise FormatError(path, field, f"an integer ≥ {minimum}, got {value}")
    return value


def parse_camera(path: Path, data: Any) -> Camera:
    if not isinstance(data, dict):
        raise FormatError(path, "camera", "an object with width, height, K, T_world_camera")
    width = _int(path, "camera.width", data.get("width"), 1)
    height = _int(path, "camera.height", data.get("height"), 1)
    K = _matrix(path, "camera.K", data.get("K"), (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or np.any(K[2, :2] != 0):
        raise FormatError(path, "camera.K", "intrinsics [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")
    T = _matrix(path, "camera.T_world_camera", data.get("T_world_camera"), (4, 4))
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-4):
        raise FormatError(path, "camera.T_world_camera", "a rigid transform (rotation + translation)")
    unit = data.get("depth_unit_m", 0.001)
    if not isinstance(unit, (int, float)) or isinstance(unit, bool) or unit <= 0:
        raise FormatError(path, "camera.depth_unit_m", "a positive number of metres per depth unit")
    return Camera(width, height, K, T, float(unit))


def parse_scene(path: Path, data: dict) -> Scene:
    """Scene from the parsed ``scene.json`` at ``path`` (its folder is the scene root)."""
    _check_schema(path, data, SCENE_SCHEMA)
    scene_id = data.get("id")
    if not isinstance(scene_id, str) or not scene_id:
        raise FormatError(path, "id", "a non-empty string")
    camera = parse_camera(path, data.get("camera"))
    source = data.get("source", "capture")
    if source not in SOURCES:
        raise FormatError(path, "source", f"one of {', '.join(SOURCES)}, got {source!r}")
    images = data.get("images", DEFAULT_IMAGES)
    if not isinstance(images, dict) or "rgb" not in images or "depth" not in images:
        raise FormatError(path, "images", "an object naming at least the rgb and depth files")
    root = path.parent
    for name, rel in images.items():
        if name not in IMAGE_NAMES:
            raise FormatError(path, f"images.{name}", f"one of {', '.join(IMAGE_NAMES)}")
        resolve_inside(root, rel, path, f"images.{name}")
    objects = data.get("objects", [])
    if not isinstance(objects, list):
        raise FormatError(path, "objects", "a list")
    for key in ("generator", "provenance"):
        if not isinstance(data.get(key, {}), dict):
            raise FormatError(path, key, "an object")
    return Scene(id=scene_id, root=root, camera=camera, source=source, images=dict(images),
                 generator=data.get("generator", {}), objects=objects,
                 provenance=data.get("provenance", {}))


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    return {
        "schema": SCENE_SCHEMA,
        "id": scene.id,
        "source": scene.source,
        "camera": scene.camera.to_dict(),
        "images": dict(scene.images),
        "generator": scene.generator,
        "provenance": scene.provenance,
        "objects": scene.objects,
    }


def _parse_grasp(path: Path, field: str, g: Any) -> Grasp:
    keys = ("cx", "cy", "w", "h", "theta_deg")
    if not isinstance(g, dict) or any(k not in g for k in keys):
        raise FormatError(path, field, f"an object with {', '.join(keys)}")
    vals = []
    for k in keys:
        v = g[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise FormatError(path, f"{field}.{k}", f"a finite number, got {v!r}")
        vals.append(float(v))
    if vals[2] <= 0 or vals[3] <= 0:
        raise FormatError(path, field, "positive w and h")
    contacts = g.get("contacts")
    if contacts is not None:
        pts = _vectors(path, f"{field}.contacts", contacts, 2, "two [x, y, z] points in metres")
        contacts = (pts[0], pts[1])
    approach = g.get("approach")
    if approach is not None:
        (approach,) = _vectors(path, f"{field}.approach", [approach], 1, "a unit [x, y, z] vector")
        if abs(float(np.linalg.norm(approach)) - 1.0) > 1e-3:
            raise FormatError(path, f"{field}.approach", f"a unit [x, y, z] vector, got {g['approach']}")
    return Grasp(*vals, contacts=contacts, approach=approach)


def _vectors(path: Path, field: str, value: Any, n: int, expected: str
             ) -> list[tuple[float, float, float]]:
    """``n`` finite 3-vectors, or a FormatError naming ``field``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if (arr is None or arr.shape != (n, 3) or not np.all(np.isfinite(arr))
            or any(isinstance(v, bool) for row in value for v in row)):
        raise FormatError(path, field, expected)
    return [tuple(float(v) for v in row) for row in arr]


def parse_labels(path: Path, data: dict, camera: Camera | None = None) -> Labels:
    """Labels from the parsed ``labels.json``; with ``camera``, boxes are checked against the
    image size. Relations are checked to form a valid (acyclic) graph."""
    _check_schema(path, data, LABELS_SCHEMA)
    raw_objects = data.get("objects", [])
    if not isinstance(raw_objects, list):
        raise FormatError(path, "objects", "a list")
    objects = []
    seen: set[int] = set()
    for k, o in enumerate(raw_objects):
        f = f"objects[{k}]"
        if not isinstance(o, dict):
            raise FormatError(path, f, "an object with id, category, bbox")
        oid = _int(path, f"{f}.id", o.get("id"), 0)
        if oid in seen:
            raise FormatError(path, f"{f}.id", f"a unique id; {oid} is used twice")
        seen.add(oid)
        cat = o.get("category")
        if not isinstance(cat, str) or not cat.strip():
            raise FormatError(path, f"{f}.category", "a non-empty string")
        bbox = o.get("bbox")
        if (not isinstance(bbox, list) or len(bbox) != 4
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in bbox)):
            raise FormatError(path, f"{f}.bbox", "[x1, y1, x2, y2] in pixels")
        x1, y1, x2, y2 = (int(round(v)) for v in bbox)
        if not (x1 < x2 and y1 < y2):
            raise FormatError(path, f"{f}.bbox", f"x1 < x2 and y1 < y2, got {bbox}")
        if camera is not None and (x1 < 0 or y1 < 0 or x2 > camera.width or y2 > camera.height):
            raise FormatError(path, f"{f}.bbox", f"a box inside the {camera.width}×{camera.height} "
                                                  f"image (0-based, x2/y2 exclusive), got {bbox}")
        inst = o.get("instance")
        if inst is not None:
            inst = _int(path, f"{f}.instance", inst, 1)
        grasps = o.get("grasps", [])
        if not isinstance(grasps, list):
            raise FormatError(path, f"{f}.grasps", "a list")
        objects.append(LabeledObject(
            oid, cat.strip(), (x1, y1, x2, y2), inst,
            tuple(_parse_grasp(path, f"{f}.grasps[{j}]", g) for j, g in enumerate(grasps))))
    raw_rel = data.get("relations", [])
    if not isinstance(raw_rel, list):
        raise FormatError(path, "relations", "a list of {child, parent}")
    relations = []
    for k, r in enumerate(raw_rel):
        if not isinstance(r, dict) or "child" not in r or "parent" not in r:
            raise FormatError(path, f"relations[{k}]", "an object {child, parent}")
        relations.append(Relation(_int(path, f"relations[{k}].child", r["child"]),
                                  _int(path, f"relations[{k}].parent", r["parent"])))
    try:
        RelationGraph([o.id for o in objects], relations)
    except RelationError as exc:
        raise FormatError(path, "relations", f"an acyclic graph of known objects: {exc}") from None
    status = data.get("status", "unlabeled")
    if status not in STATUSES:
        raise FormatError(path, "status", f"one of {', '.join(STATUSES)}, got {status!r}")
    for key in ("updated_at", "updated_by"):
        if data.get(key) is not None and not isinstance(data.get(key), str):
            raise FormatError(path, key, "a string or null")
    return Labels(tuple(objects), tuple(dict.fromkeys(relations)), status,
                  data.get("updated_at"), data.get("updated_by"))


def load_scene(scene_dir: Path) -> Scene:
    path = Path(scene_dir) / SCENE_FILE
    return parse_scene(path, read_json(path))


def load_labels(scene_dir: Path, camera: Camera | None = None) -> Labels:
    """The labels of a scene; an empty ``Labels`` when the scene has no labels.json yet."""
    path = Path(scene_dir) / LABELS_FILE
    if not path.exists():
        return Labels()
    return parse_labels(path, read_json(path), camera)


def save_labels(scene_dir: Path, labels: Labels, camera: Camera | None = None) -> None:
    """Validate then atomically replace labels.json; an invalid label set is never written."""
    path = Path(scene_dir) / LABELS_FILE
    data = labels.to_dict()
    parse_labels(path, data, camera)  # refuse to write what we could not read back
    write_json_atomic(path, data)


def write_scene(scene_dir: Path, scene: dict[str, Any] | Scene, labels: Labels, rgb: np.ndarray,
                depth: np.ndarray, instances: np.ndarray | None = None) -> None:
    """Write a complete scene folder: images first, then scene.json, then labels.json, each
    atomically, so a folder with a scene.json always has its images."""
    scene_dir = Path(scene_dir)
    scene_dir.mkdir(parents=True, exist_ok=True)
    data = scene_to_dict(scene) if isinstance(scene, Scene) else dict(scene)
    data = {"schema": SCENE_SCHEMA, **{k: v for k, v in data.items() if k != "schema"}}
    images = dict(DEFAULT_IMAGES)
    if instances is None:
        images.pop("instances")
    data["images"] = images
    parsed = parse_scene(scene_dir / SCENE_FILE, data)
    cam = parsed.camera
    if rgb.shape != (cam.height, cam.width, 3) or rgb.dtype != np.uint8:
        raise FormatError(scene_dir / "rgb.png", "size", f"uint8 ({cam.height}, {cam.width}, 3)")
    for name, arr in (("depth", depth), ("instances", instances)):
        if arr is not None and (arr.shape != (cam.height, cam.width) or arr.dtype != np.uint16):
            raise FormatError(scene_dir / f"{name}.png", "size", f"uint16 ({cam.height}, {cam.width})")
    write_png_atomic(scene_dir / images["rgb"], rgb)
    write_png_atomic(scene_dir / images["depth"], depth)
    if instances is not None:
        write_png_atomic(scene_dir / images["instances"], instances)
    write_json_atomic(scene_dir / SCENE_FILE, data)
    save_labels(scene_dir, labels, cam)
