"""VMRD (Visual Manipulation Relationship Dataset): import into and export from the native format.

Layout (shared/reference/datasets.md)::

    <root>/Annotations/<id>.xml     Pascal-VOC objects with index, father/num, children/num
    <root>/Grasps/<id>.txt          "x1 y1 x2 y2 x3 y3 x4 y4 index" per line (optional)
    <root>/JPEGImages/<id>.jpg
    <root>/ImageSets/Main/<split>.txt   one id per line

Boxes are 1-based in the files: the reference loader subtracts 1 from all four numbers, so an
inclusive 0-based box [xmin−1, ymin−1, xmax−1, ymax−1] — the native exclusive box is
[xmin−1, ymin−1, xmax, ymax]. Grasp corners are taken as they are, as the loader does. VMRD has
neither depth nor intrinsics: imported scenes have no depth image and a nominal camera.
"""
from __future__ import annotations

import io
from collections.abc import Callable, Iterable
from pathlib import Path
# writing only: untrusted files are read through defusedxml (xml_safe)
from xml.etree.ElementTree import Element, SubElement, indent, tostring

import numpy as np
from PIL import Image

from ..atomic import write_bytes_atomic
from ..errors import FormatError, RelationError
from ..labels import Grasp, LabeledObject, Labels, Relation
from ..native_format import SCENE_SCHEMA, load_labels, load_scene
from ..relation_graph import RelationGraph
from .grasp_rect import corners_to_grasp, grasp_to_corners
from .output import (check_scene_id, export_sources, prepare_out, scene_target,
                     write_scene_folder)
from .report import ImportReport
from .xml_safe import XmlProblem, parse_xml

CATEGORIES = (
    "box", "banana", "notebook", "screwdriver", "toothpaste", "apple", "stapler", "mobile phone",
    "bottle", "pen", "mouse", "umbrella", "remote controller", "cans", "tape", "knife", "wrench",
    "cup", "charger", "badminton", "wallet", "wrist developer", "glasses", "pliers", "headset",
    "toothbrush", "card", "paper", "towel", "shaver", "watch",
)
"""The 31 VMRD categories, in the reference loader's class order."""

NOMINAL_FOCAL = 1.0
"""VMRD gives no intrinsics: the nominal camera has fx = fy = this × the image width."""

JPEG_QUALITY = 95
Progress = Callable[[Iterable, int], Iterable]


def _no_progress(items: Iterable, total: int) -> Iterable:
    return items


# -- import ---------------------------------------------------------------------------------------
class _Skip(Exception):
    """A problem that skips the whole annotation file."""

    def __init__(self, line: int, message: str) -> None:
        self.line = line
        super().__init__(message)


def _text(element: Element | None, lines: dict[Element, int], what: str, parent_line: int) -> str:
    if element is None or element.text is None or not element.text.strip():
        line = lines.get(element, parent_line) if element is not None else parent_line
        raise _Skip(line, f"{what}: a non-empty value")
    return element.text.strip()


def _number(element: Element | None, lines: dict[Element, int], what: str, parent_line: int,
            integer: bool = False) -> float:
    text = _text(element, lines, what, parent_line)
    line = lines.get(element, parent_line)
    try:
        value = float(text)
    except ValueError:
        raise _Skip(line, f"{what}: a number, got {text!r}") from None
    if not np.isfinite(value) or (integer and value != int(value)):
        raise _Skip(line, f"{what}: {'an integer' if integer else 'a finite number'}, got {text!r}")
    return value


def _read_image_sets(src: Path, report: ImportReport) -> dict[str, list[tuple[str, Path, int]]]:
    """Image id → [(split, file, line)] from ImageSets/Main/*.txt."""
    splits: dict[str, list[tuple[str, Path, int]]] = {}
    folder = src / "ImageSets" / "Main"
    if not folder.is_dir():
        return splits
    for path in sorted(folder.glob("*.txt")):
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            report.problem(path, 0, f"a UTF-8 text file of image ids ({exc})")
            continue
        for k, raw in enumerate(text.splitlines(), start=1):
            image_id = raw.strip()
            if image_id:
                splits.setdefault(image_id, []).append((path.stem, path, k))
    return splits


def _parse_objects(root: Element, lines: dict[Element, int], width: int, height: int,
                   path: Path, report: ImportReport
                   ) -> tuple[list[LabeledObject], list[Relation]]:
    """Objects and relations of one annotation; raises _Skip for anything that would make the
    scene wrong (a box, an index, a dangling or cyclic relation)."""
    objects: list[LabeledObject] = []
    fathers: dict[int, list[tuple[int, int]]] = {}  # index → [(parent index, line)]
    children: dict[int, list[tuple[int, int]]] = {}
    line_of: dict[int, int] = {}
    for element in root.findall("object"):
        line = lines.get(element, 0)
        name = _text(element.find("name"), lines, "object/name", line).lower()
        index = int(_number(element.find("index"), lines, "object/index", line, integer=True))
        if index < 0:
            raise _Skip(lines.get(element.find("index"), line), f"object/index: ≥ 0, got {index}")
        if index in line_of:
            raise _Skip(line, f"object/index: unique in the image; {index} is also used on "
                              f"line {line_of[index]}")
        line_of[index] = line
        box_el = element.find("bndbox")
        if box_el is None:
            raise _Skip(line, "object/bndbox: xmin, ymin, xmax, ymax")
        box_line = lines.get(box_el, line)
        xmin, ymin, xmax, ymax = (
            _number(box_el.find(tag), lines, f"bndbox/{tag}", box_line)
            for tag in ("xmin", "ymin", "xmax", "ymax"))
        if not (xmin <= xmax and ymin <= ymax):
            raise _Skip(box_line, f"bndbox: xmin ≤ xmax and ymin ≤ ymax, got "
                                  f"({xmin:g}, {ymin:g}, {xmax:g}, {ymax:g})")
        x1, y1, x2, y2 = (int(round(v)) for v in (xmin - 1, ymin - 1, xmax, ymax))
        clipped = (max(x1, 0), max(y1, 0), min(x2, width), min(y2, height))
        if clipped[0] >= clipped[2] or clipped[1] >= clipped[3]:
            raise _Skip(box_line, f"bndbox: a box inside the {width}×{height} image (1-based), got "
                                  f"({xmin:g}, {ymin:g}, {xmax:g}, {ymax:g})")
        if clipped != (x1, y1, x2, y2):
            report.warn(path, box_line, f"bndbox of object {index} clipped to the "
                                        f"{width}×{height} image")
        for tag, table in (("father", fathers), ("children", children)):
            holder = element.find(tag)
            for num in (holder.findall("num") if holder is not None else []):
                other = int(_number(num, lines, f"{tag}/num", line, integer=True))
                table.setdefault(index, []).append((other, lines.get(num, line)))
        objects.append(LabeledObject(index, name, clipped))
    # Union of both sides: j in children[i] ⇔ i in father[j]; one-sided files are repaired.
    edges: dict[Relation, None] = {}
    for index, parents in fathers.items():
        for parent, line in parents:
            edges[_relation(index, parent, line, line_of)] = None
    for index, kids in children.items():
        for child, line in kids:
            edges[_relation(child, index, line, line_of)] = None
    relations = list(edges)
    try:
        RelationGraph([o.id for o in objects], relations)
    except RelationError as exc:
        raise _Skip(line_of.get(exc.objects[0], 0) if exc.objects else 0,
                    f"father/children: an acyclic graph ({exc})") from None
    return objects, relations


def _relation(child: int, parent: int, line: int, known: dict[int, int]) -> Relation:
    for i in (child, parent):
        if i not in known:
            raise _Skip(line, f"father/children: the index of an object of this image, got {i}")
    if child == parent:
        raise _Skip(line, f"father/children: another object, but object {child} names itself")
    return Relation(child, parent)


def _read_grasps(path: Path, objects: list[LabeledObject], width: int, height: int,
                 report: ImportReport) -> list[LabeledObject]:
    """Objects with their grasps from Grasps/<id>.txt attached by index; a bad line is reported
    and skipped, the others kept."""
    if not path.exists():
        return objects
    by_index: dict[int, list[Grasp]] = {o.id: [] for o in objects}
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        report.problem(path, 0, f"a UTF-8 text file of grasps ({exc}); grasps skipped")
        return objects
    for k, raw in enumerate(text.splitlines(), start=1):
        fields = raw.split()
        if not fields:
            continue
        try:
            values = [float(f) for f in fields]
        except ValueError:
            report.problem(path, k, f"9 numbers 'x1 y1 x2 y2 x3 y3 x4 y4 index', got {raw.strip()!r}")
            continue
        if len(values) != 9 or not all(np.isfinite(values)):
            report.problem(path, k, f"9 numbers 'x1 y1 x2 y2 x3 y3 x4 y4 index', got {len(values)}")
            continue
        index = values[8]
        if index != int(index) or int(index) not in by_index:
            report.problem(path, k, f"index: an object of this image "
                                    f"({', '.join(map(str, by_index))}), got {fields[8]}")
            continue
        grasp = corners_to_grasp(np.array(values[:8]).reshape(4, 2))
        if grasp.w <= 0 or grasp.h <= 0:
            report.problem(path, k, "corners: a rectangle with positive width and height")
            continue
        if not (0 <= grasp.cx < width and 0 <= grasp.cy < height):
            report.problem(path, k, f"corners: a rectangle centred inside the {width}×{height} image")
            continue
        by_index[int(index)].append(grasp)
    return [LabeledObject(o.id, o.category, o.bbox, o.instance, tuple(by_index[o.id]))
            for o in objects]


def nominal_camera(width: int, height: int) -> dict:
    """Camera block for an image without intrinsics: centred principal point, fx = fy = width,
    camera frame = world frame (no table plane is known)."""
    f = NOMINAL_FOCAL * width
    return {"width": width, "height": height,
            "K": [[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]],
            "T_world_camera": np.eye(4).tolist(), "depth_unit_m": 0.001}


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image header; the pixels are decoded when the scene is written."""
    with Image.open(path) as img:
        return img.size


def import_vmrd(src: Path, out: Path, progress: Progress = _no_progress) -> ImportReport:
    """Convert every Annotations/<id>.xml of ``src`` into a scene folder ``out/<id>``. Raises
    FormatError when ``src`` is not a VMRD folder at all."""
    src, report = Path(src), ImportReport()
    annotations = src / "Annotations"
    if not annotations.is_dir():
        raise FormatError(src, "Annotations", "a VMRD folder (Annotations/, JPEGImages/, "
                                              "Grasps/, ImageSets/Main/)")
    out = prepare_out(out)
    splits = _read_image_sets(src, report)
    files = sorted(annotations.glob("*.xml"))
    ids = {p.stem for p in files}
    for image_id, entries in splits.items():
        if image_id not in ids:
            for split, path, line in entries:
                report.problem(path, line, f"image id {image_id!r} has no Annotations/{image_id}.xml")
    for path in progress(files, len(files)):
        _import_one(src, path, out, [s for s, _, _ in splits.get(path.stem, [])], report)
    return report


def _import_one(src: Path, path: Path, out: Path, splits: list[str], report: ImportReport) -> None:
    image_id = path.stem
    target, why = scene_target(out, image_id)
    if target is None:
        report.problem(path, 0, why)
        return
    try:
        root, lines = parse_xml(path)
    except XmlProblem as exc:
        report.problem(path, exc.line, str(exc))
        return
    jpeg = src / "JPEGImages" / f"{image_id}.jpg"
    try:
        width, height = _image_size(jpeg)
    except FileNotFoundError:
        report.problem(path, 0, f"an image {jpeg} (it is missing)")
        return
    except Exception as exc:  # PIL raises many types for corrupt files
        report.problem(jpeg, 0, f"a readable JPEG image ({exc})")
        return
    problems_before = len(report.problems)
    try:
        if root.tag != "annotation":
            raise _Skip(lines.get(root, 1), f"a Pascal-VOC <annotation>, got <{root.tag}>")
        objects, relations = _parse_objects(root, lines, width, height, path, report)
    except _Skip as exc:
        report.problem(path, exc.line, str(exc))
        return
    grasp_file = src / "Grasps" / f"{image_id}.txt"
    objects = _read_grasps(grasp_file, objects, width, height, report)
    scene = {
        "schema": SCENE_SCHEMA, "id": image_id, "source": "vmrd",
        "camera": nominal_camera(width, height),
        "generator": {},
        "provenance": {"dataset": "vmrd", "image_id": image_id, "splits": splits,
                       "annotation": f"Annotations/{image_id}.xml",
                       "grasps": f"Grasps/{image_id}.txt" if grasp_file.exists() else None,
                       "note": "VMRD is RGB only: no depth; camera.K is nominal"},
        "objects": [],
    }
    labels = Labels(tuple(objects), tuple(relations), "labeled" if objects else "unlabeled")
    try:
        write_scene_folder(target, scene, labels, jpeg, None)  # the JPEG kept as it is
    except FormatError as exc:
        del report.problems[problems_before:]  # the scene is skipped as a whole
        report.problem(path, 0, f"cannot be converted: {exc}")
        return
    report.written.append(image_id)


# -- export ---------------------------------------------------------------------------------------
def _split_of(scene) -> list[str]:
    """VMRD splits of a scene: its own (imported from VMRD) or test / trainval by the
    generator's asset split."""
    own = scene.provenance.get("splits") if scene.source == "vmrd" else None
    if isinstance(own, list) and own and all(isinstance(s, str) for s in own):
        return own
    return ["test" if scene.generator.get("split") == "test" else "trainval"]


def annotation_xml(image_id: str, width: int, height: int, labels: Labels) -> bytes:
    """Annotations/<id>.xml: 1-based boxes, index, and both father and children filled."""
    graph = RelationGraph.from_labels(labels)
    root = Element("annotation")
    SubElement(root, "folder").text = "VMRD"
    SubElement(root, "filename").text = f"{image_id}.jpg"
    size = SubElement(root, "size")
    for tag, value in (("width", width), ("height", height), ("depth", 3)):
        SubElement(size, tag).text = str(value)
    for obj in labels.objects:
        el = SubElement(root, "object")
        SubElement(el, "name").text = obj.category
        SubElement(el, "pose").text = "Unspecified"
        SubElement(el, "truncated").text = "0"
        SubElement(el, "difficult").text = "0"
        box = SubElement(el, "bndbox")
        x1, y1, x2, y2 = obj.bbox
        for tag, value in (("xmin", x1 + 1), ("ymin", y1 + 1), ("xmax", x2), ("ymax", y2)):
            SubElement(box, tag).text = str(value)
        SubElement(el, "index").text = str(obj.id)
        for tag, others in (("father", graph.parents(obj.id)), ("children", graph.children(obj.id))):
            holder = SubElement(el, tag)
            for other in others:
                SubElement(holder, "num").text = str(other)
    indent(root)
    return tostring(root, encoding="utf-8", xml_declaration=False) + b"\n"


def grasps_text(labels: Labels) -> str:
    """Grasps/<id>.txt: four corners and the object's index per line."""
    rows = []
    for obj in labels.objects:
        for g in obj.grasps:
            corners = grasp_to_corners(g).reshape(-1)
            rows.append(" ".join(repr(round(float(v), 9) + 0.0) for v in corners) + f" {obj.id}")
    return "".join(row + "\n" for row in rows)


def _jpeg_bytes(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def export_vmrd(src: Path, out: Path, progress: Progress = _no_progress) -> ImportReport:
    """Write the scenes below ``src`` (a scene or a folder of scenes) as a VMRD folder ``out``."""
    folders, report, out = export_sources(src, out)
    for sub in ("Annotations", "Grasps", "JPEGImages", "ImageSets/Main"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    split_ids: dict[str, list[str]] = {"trainval": [], "test": []}
    unknown: set[str] = set()
    for folder in progress(folders, len(folders)):
        try:
            scene = load_scene(folder)
            labels = load_labels(folder, scene.camera)
            rgb = scene.rgb()  # readable and of the camera's size
            rgb_path = scene.image_path("rgb")
            if rgb_path.suffix.lower() in (".jpg", ".jpeg"):
                jpeg = rgb_path.read_bytes()  # a JPEG capture is copied: no second JPEG loss
            else:
                jpeg = _jpeg_bytes(rgb)
        except FormatError as exc:
            report.problem(exc.path, 0, f"{exc.field}: {exc.expected}")
            continue
        why = check_scene_id(scene.id)
        if why:
            report.problem(folder / "scene.json", 0, why)
            continue
        write_bytes_atomic(out / "JPEGImages" / f"{scene.id}.jpg", jpeg)
        write_bytes_atomic(out / "Grasps" / f"{scene.id}.txt", grasps_text(labels).encode())
        write_bytes_atomic(out / "Annotations" / f"{scene.id}.xml",
                           annotation_xml(scene.id, scene.camera.width, scene.camera.height, labels))
        for split in _split_of(scene):
            split_ids.setdefault(split, []).append(scene.id)
        unknown |= {o.category for o in labels.objects} - set(CATEGORIES)
        report.written.append(scene.id)
    for split, ids in split_ids.items():
        if check_scene_id(split) is None:
            write_bytes_atomic(out / "ImageSets" / "Main" / f"{split}.txt",
                               "".join(f"{i}\n" for i in ids).encode())
    if unknown:
        report.warn(out / "Annotations", 0, "categories outside the 31 of VMRD (a loader with the "
                                            f"VMRD class list will not know them): {', '.join(sorted(unknown))}")
    return report
