"""Export: native → VMRD → native keeps boxes, categories, relations and grasps exactly; the
VMRD files follow the reference loader; COCO JSON loads in pycocotools with the true masks."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from defusedxml.ElementTree import parse

from annotator import Grasp, Relation, Store, load_labels, load_scene, save_labels
from annotator.formats import export_coco, export_vmrd, import_vmrd
from scene_factory import make_box_scene

GRASPS = {1: (Grasp(300.0, 260.0, 40.0, 12.5, 30.0), Grasp(310.5, 255.25, 22.0, 8.0, -89.5)),
          3: (Grasp(320.0, 200.0, 30.0, 10.0, 90.0),)}


@pytest.fixture
def scenes(tmp_path: Path) -> Path:
    root = tmp_path / "native"
    for n, scene_id in ((4, "four"), (5, "five")):
        folder = make_box_scene(root, n_objects=n, scene_id=scene_id)
        labels = load_labels(folder)
        objects = tuple(replace(o, grasps=GRASPS.get(o.id, ())) for o in labels.objects)
        relations = labels.relations + ((Relation(n, 1),) if n == 5 else ())  # two parents of none
        save_labels(folder, replace(labels, objects=objects, relations=relations))
    return root


def test_native_vmrd_native_round_trip_is_exact(scenes: Path, tmp_path: Path):
    report = export_vmrd(scenes, tmp_path / "vmrd")
    assert sorted(report.written) == ["five", "four"] and report.exit_code == 0
    back = import_vmrd(tmp_path / "vmrd", tmp_path / "back")
    assert back.exit_code == 0 and sorted(back.written) == ["five", "four"]
    for key in ("four", "five"):
        before = load_labels(scenes / key)
        after = load_labels(tmp_path / "back" / key)
        assert [(o.id, o.category, o.bbox, o.grasps) for o in after.objects] == \
               [(o.id, o.category, o.bbox, o.grasps) for o in before.objects]
        assert set(after.relations) == set(before.relations)


def test_vmrd_files_follow_the_reference_loader(scenes: Path, tmp_path: Path):
    export_vmrd(scenes, tmp_path / "vmrd")
    root = tmp_path / "vmrd"
    labels = load_labels(scenes / "five")
    # read as datasets/vmrd.py does: boxes minus one, index, father/num and children/num
    objs = parse(root / "Annotations" / "five.xml").getroot().findall("object")
    assert len(objs) == len(labels.objects)
    children, fathers = {}, {}
    for el, obj in zip(objs, labels.objects):
        box = el.find("bndbox")
        x1, y1, x2, y2 = (float(box.find(t).text) - 1 for t in ("xmin", "ymin", "xmax", "ymax"))
        assert (x1, y1, x2 + 1, y2 + 1) == obj.bbox  # the loader's inclusive 0-based box
        index = int(el.find("index").text)
        assert index == obj.id and el.find("name").text.lower().strip() == obj.category
        fathers[index] = {int(n.text) for n in el.find("father").findall("num")}
        children[index] = {int(n.text) for n in el.find("children").findall("num")}
    for i in fathers:  # both sides filled and agreeing
        for j in fathers[i]:
            assert i in children[j]
        for j in children[i]:
            assert i in fathers[j]
    assert {(c, p) for c in fathers for p in fathers[c]} == \
           {(r.child, r.parent) for r in labels.relations}
    lines = (root / "Grasps" / "five.txt").read_text().splitlines()
    assert len(lines) == 3
    for line in lines:
        fields = line.split(" ")  # the loader splits on single spaces
        assert len(fields) == 9 and int(float(fields[8])) in GRASPS
    assert (root / "JPEGImages" / "five.jpg").exists()
    # generated scenes have no VMRD split: all go to trainval, and test.txt exists
    assert (root / "ImageSets" / "Main" / "trainval.txt").read_text().split() == ["five", "four"]
    assert (root / "ImageSets" / "Main" / "test.txt").read_text() == ""


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # inside pycocotools
def test_coco_export_loads_in_pycocotools(scenes: Path, tmp_path: Path):
    from pycocotools import mask as mask_utils
    from pycocotools.coco import COCO

    report = export_coco(scenes, tmp_path / "coco")
    assert report.exit_code == 0
    coco = COCO(str(tmp_path / "coco" / "annotations.json"))
    data = json.loads((tmp_path / "coco" / "annotations.json").read_text())
    assert len(coco.getImgIds()) == 2
    assert {c["name"] for c in coco.loadCats(coco.getCatIds())} == {"box", "book", "block"}
    store = Store(scenes)
    for img in coco.loadImgs(coco.getImgIds()):
        scene, labels = store.load(img["stacklens_scene"])
        assert (tmp_path / "coco" / img["file_name"]).read_bytes() == \
               scene.image_path("rgb").read_bytes()
        anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
        assert len(anns) == len(labels.objects)
        inst = scene.instances()
        ann_of = {}
        for ann, obj in zip(anns, labels.objects):
            x1, y1, x2, y2 = obj.bbox
            assert ann["bbox"] == [x1, y1, x2 - x1, y2 - y1]
            assert coco.loadCats(ann["category_id"])[0]["name"] == obj.category
            mask = coco.annToMask(ann).astype(bool)
            assert np.array_equal(mask, inst == obj.instance)
            assert ann["area"] == mask.sum() == mask_utils.area(ann["segmentation"])
            ann_of[obj.id] = ann["id"]
        rels = {(r["child"], r["parent"]) for r in data["stacklens_relations"]
                if r["image_id"] == img["id"]}
        assert rels == {(ann_of[r.child], ann_of[r.parent]) for r in labels.relations}


def test_coco_without_masks_has_box_areas(scenes: Path, tmp_path: Path):
    folder = scenes / "four"
    labels = load_labels(folder)
    save_labels(folder, replace(labels, objects=tuple(replace(o, instance=None)
                                                      for o in labels.objects)))
    export_coco(folder, tmp_path / "coco")
    data = json.loads((tmp_path / "coco" / "annotations.json").read_text())
    for ann in data["annotations"]:
        assert "segmentation" not in ann and ann["area"] == ann["bbox"][2] * ann["bbox"][3]


def test_export_of_a_vmrd_scene_keeps_its_split(tmp_path: Path):
    from test_formats_vmrd import _annotation, _object, write_vmrd

    src = write_vmrd(tmp_path / "VMRD", {"00007": _annotation(_object("cup", 1, (2, 2, 9, 9)))},
                     image_sets={"test": "00007\n"})
    import_vmrd(src, tmp_path / "native")
    assert load_scene(tmp_path / "native" / "00007").provenance["splits"] == ["test"]
    export_vmrd(tmp_path / "native", tmp_path / "again")
    assert (tmp_path / "again" / "ImageSets" / "Main" / "test.txt").read_text() == "00007\n"
