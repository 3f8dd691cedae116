"""COCO detection export: ``annotations.json`` and the images, plus the relations.

``images`` [{id, file_name, width, height}], ``annotations`` [{id, image_id, category_id,
bbox [x, y, w, h], area, iscrowd, segmentation}] — the segmentation is the object's instance
mask as compressed RLE (pycocotools' encoding) where the scene has one, and
left out where it has none (area is then the box area) — and ``categories`` [{id, name}].
StackLens adds ``stacklens_relations`` [{image_id, child, parent}] (annotation ids: the child
rests on the parent) and, per annotation, ``stacklens_object_id``.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from ..atomic import write_bytes_atomic, write_json_atomic
from ..errors import FormatError
from ..native_format import load_labels, load_scene
from .output import check_scene_id, export_sources
from .report import ImportReport

ANNOTATIONS_FILE = "annotations.json"
IMAGES_DIR = "images"
Progress = Callable[[Iterable, int], Iterable]


def mask_rle(mask: np.ndarray) -> dict:
    """COCO compressed RLE of a boolean mask, JSON-ready (``counts`` as text)."""
    from pycocotools import mask as mask_utils

    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


def export_coco(src: Path, out: Path, progress: Progress | None = None) -> ImportReport:
    """Write the scenes below ``src`` as one COCO detection dataset in ``out``."""
    folders, report, out = export_sources(src, out)
    (out / IMAGES_DIR).mkdir(exist_ok=True)
    images, annotations, relations = [], [], []
    categories: dict[str, int] = {}
    for folder in (progress(folders, len(folders)) if progress else folders):
        try:
            scene = load_scene(folder)
            labels = load_labels(folder, scene.camera)
            instances = scene.instances() if any(o.instance is not None for o in labels.objects) \
                else None
            rgb_path = scene.image_path("rgb")
            if rgb_path is None or not rgb_path.exists():
                raise FormatError(folder / "scene.json", "images.rgb", "an existing image file")
        except FormatError as exc:
            report.problem(exc.path, 0, f"{exc.field}: {exc.expected}")
            continue
        why = check_scene_id(scene.id)
        if why:
            report.problem(folder / "scene.json", 0, why)
            continue
        image_id = len(images) + 1
        file_name = f"{IMAGES_DIR}/{scene.id}{rgb_path.suffix.lower()}"
        # the capture's own bytes, no re-encoding; an atomic replace never follows a symlink
        write_bytes_atomic(out / file_name, rgb_path.read_bytes())
        images.append({"id": image_id, "file_name": file_name, "width": scene.camera.width,
                       "height": scene.camera.height, "stacklens_scene": scene.id})
        ann_of: dict[int, int] = {}
        for obj in labels.objects:
            category_id = categories.setdefault(obj.category, len(categories) + 1)
            x1, y1, x2, y2 = obj.bbox
            ann = {"id": len(annotations) + 1, "image_id": image_id, "category_id": category_id,
                   "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1),
                   "iscrowd": 0, "stacklens_object_id": obj.id}
            if instances is not None and obj.instance is not None:
                mask = instances == obj.instance
                if mask.any():
                    ann["segmentation"] = mask_rle(mask)
                    ann["area"] = int(mask.sum())
            annotations.append(ann)
            ann_of[obj.id] = ann["id"]
        relations += [{"image_id": image_id, "child": ann_of[r.child], "parent": ann_of[r.parent]}
                      for r in labels.relations]
        report.written.append(scene.id)
    write_json_atomic(out / ANNOTATIONS_FILE, {
        "info": {"description": "exported by StackLens", "version": "1"},
        "images": images,
        "annotations": annotations,
        "categories": [{"id": i, "name": n, "supercategory": "object"} for n, i in categories.items()],
        "stacklens_relations": relations,
    })
    return report
