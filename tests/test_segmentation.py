"""annotator.segmentation: a rectangle → the front-most object's mask (IoU with the truth)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annotator import Store, bbox_from_mask
from annotator.relation_diff import diff_relations
from annotator.segmentation import add_instance, segment_rectangle, write_instances
from annotator import Relation

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _pad(bbox, margin, camera):
    x1, y1, x2, y2 = bbox
    return (max(0, x1 - margin), max(0, y1 - margin), min(camera.width, x2 + margin),
            min(camera.height, y2 + margin))


def test_top_of_the_analytic_tower(box_scene: Path):
    scene, labels = Store(box_scene.parent).load("box-scene")
    inst, depth, rgb = scene.instances(), scene.depth_m(), scene.rgb()
    top = labels.object(3)  # the tower's top box
    seg = segment_rectangle(depth, rgb, scene.camera, _pad(top.bbox, 8, scene.camera))
    assert _iou(seg.mask, inst == top.instance) > 0.9
    assert len(seg.points) == seg.mask.sum() and np.all(seg.points[:, 2] > 0.09)


def test_occupied_pixels_lead_to_the_next_object(box_scene: Path):
    scene, labels = Store(box_scene.parent).load("box-scene")
    inst, depth, rgb = scene.instances(), scene.depth_m(), scene.rgb()
    middle = labels.object(2)
    seg = segment_rectangle(depth, rgb, scene.camera, _pad(middle.bbox, 6, scene.camera),
                            occupied=inst == 3)
    assert _iou(seg.mask, inst == middle.instance) > 0.85


def test_empty_table_is_refused(box_scene: Path):
    scene, _ = Store(box_scene.parent).load("box-scene")
    with pytest.raises(ValueError, match="nothing stands above the table"):
        segment_rectangle(scene.depth_m(), scene.rgb(), scene.camera, (0, 400, 60, 470))
    with pytest.raises(ValueError, match="less than 2×2"):
        segment_rectangle(scene.depth_m(), scene.rgb(), scene.camera, (5, 5, 6, 6))


def test_generated_scenes_objects_found_front_to_back():
    """On generated (PyBullet-rendered) scenes: a rectangle around each visible object, taking
    objects nearest the camera first, finds its mask."""
    store = Store(SAMPLES)
    ious = []
    for key in store.keys()[:6]:
        scene, labels = store.load(key)
        inst, depth, rgb = scene.instances(), scene.depth_m(), scene.rgb()
        objs = [o for o in labels.objects if (inst == o.instance).sum() > 150]
        objs.sort(key=lambda o: float(np.median(depth[inst == o.instance])))
        occupied = np.zeros(inst.shape, bool)
        for o in objs:
            truth = inst == o.instance
            try:
                seg = segment_rectangle(depth, rgb, scene.camera,
                                        _pad(bbox_from_mask(truth), 4, scene.camera), occupied)
            except ValueError:
                ious.append(0.0)
                continue
            ious.append(_iou(seg.mask, truth))
            occupied |= truth
    assert np.median(ious) > 0.8, ious


def test_add_instance_keeps_other_ids(tmp_path: Path):
    base = np.zeros((4, 5), np.uint16)
    base[0, 0] = 3
    mask = np.zeros((4, 5), bool)
    mask[:2, :2] = True
    out, new = add_instance(base, mask)
    assert new == 4 and out[0, 0] == 3 and out[1, 1] == 4 and base[1, 1] == 0
    taken, _ = add_instance(base, mask, keep=[])  # instance 3's object was deleted
    assert taken[0, 0] == 4
    write_instances(tmp_path / "instances.png", out)
    from PIL import Image
    assert np.array_equal(np.asarray(Image.open(tmp_path / "instances.png")), out)


def test_relation_diff():
    d = diff_relations([(2, 1), (3, 2), (4, 1)], [(2, 1), (2, 3), (5, 4)])
    assert d.agreed == (Relation(2, 1),) and d.reversed == (Relation(3, 2),)
    assert d.missing == (Relation(5, 4),) and d.extra == (Relation(4, 1),)
    assert diff_relations([(2, 1)], [(2, 1)]).agrees
