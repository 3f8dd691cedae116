"""VMRD import from hand-written files: 1-based boxes, one-sided father/children, grasps by
index, ImageSets, malformed and hostile XML; and the grasp corner conversion."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from annotator import Grasp, Relation, Store, load_labels, load_scene, validate_scene
from annotator.formats import corners_to_grasp, grasp_to_corners, import_vmrd
from annotator.formats.grasp_rect import fold_angle

W, H = 64, 48


def _object(name: str, index: int, box: tuple[int, int, int, int], fathers=(), children=(),
            father_tag: bool = True) -> str:
    xmin, ymin, xmax, ymax = box
    f = "".join(f"<num>{i}</num>" for i in fathers)
    c = "".join(f"<num>{i}</num>" for i in children)
    father = f"    <father>{f}</father>\n" if father_tag else ""
    return (f"  <object>\n    <name> {name} </name>\n    <difficult>0</difficult>\n"
            f"    <bndbox><xmin>{xmin}</xmin><ymin>{ymin}</ymin><xmax>{xmax}</xmax>"
            f"<ymax>{ymax}</ymax></bndbox>\n    <index>{index}</index>\n{father}"
            f"    <children>{c}</children>\n  </object>\n")


def _annotation(*objects: str) -> str:
    return ("<annotation>\n  <filename>x.jpg</filename>\n"
            f"  <size><width>{W}</width><height>{H}</height><depth>3</depth></size>\n"
            + "".join(objects) + "</annotation>\n")


BOMB = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
 <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
 <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
 <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
 <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
 <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<annotation><object><name>&lol9;</name></object></annotation>
"""

EXTERNAL = """<?xml version="1.0"?>
<!DOCTYPE a [<!ENTITY secret SYSTEM "file:///etc/passwd">]>
<annotation><object><name>&secret;</name></object></annotation>
"""


def write_vmrd(root: Path, annotations: dict[str, str], grasps: dict[str, str] | None = None,
               image_sets: dict[str, str] | None = None) -> Path:
    for sub in ("Annotations", "JPEGImages", "Grasps", "ImageSets/Main"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for image_id, xml in annotations.items():
        (root / "Annotations" / f"{image_id}.xml").write_text(xml)
        Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(
            root / "JPEGImages" / f"{image_id}.jpg")
    for image_id, text in (grasps or {}).items():
        (root / "Grasps" / f"{image_id}.txt").write_text(text)
    for split, text in (image_sets or {}).items():
        (root / "ImageSets" / "Main" / f"{split}.txt").write_text(text)
    return root


@pytest.fixture
def vmrd(tmp_path: Path) -> Path:
    # 00001: a pen (index 3) on a notebook (1) on a box (2); only "father" is filled for the pen,
    # only "children" for the notebook → box edge.
    good = _annotation(
        _object("Notebook", 1, (11, 6, 40, 30), children=()),  # its parent is given by the box
        _object("box", 2, (1, 1, 64, 48), children=(1,), father_tag=False),
        _object("pen", 3, (20, 10, 30, 12), fathers=(1,)),
    )
    return write_vmrd(tmp_path / "VMRD", {
        "00001": good,
        "00002": _annotation(_object("cup", 1, (5, 5, 10, 10))).replace("</object>\n</annotation>",
                                                                        "</object>\n"),  # truncated
        "00003": BOMB,
        "00004": EXTERNAL,
        "00005": _annotation(_object("cup", 1, (5, 5, 10, 10), fathers=(2,)),
                             _object("cup", 2, (5, 5, 10, 10), fathers=(1,))),  # a cycle
        "00006": _annotation(_object("cup", 1, (5, 5, 10, 10), fathers=(9,))),  # unknown index
    }, grasps={
        "00001": "20 10 30 10 30 14 20 14 3\n"  # a 10×4 grasp on the pen
                 "1 2 3\n"  # too few numbers
                 "1 1 5 1 5 3 1 3 7\n",  # no object 7
    }, image_sets={"trainval": "00001\n00002\n", "test": "00003\n00099\n"})


def test_vmrd_import_converts_boxes_repairs_relations_and_attaches_grasps(vmrd: Path, tmp_path):
    out = tmp_path / "scenes"
    report = import_vmrd(vmrd, out)
    assert report.written == ["00001"]
    scene = load_scene(out / "00001")
    labels = load_labels(out / "00001", scene.camera)
    assert scene.source == "vmrd" and not scene.has_depth
    assert (scene.camera.width, scene.camera.height) == (W, H)
    by_id = {o.id: o for o in labels.objects}
    assert by_id[1].category == "notebook"  # lower-cased and stripped
    assert by_id[1].bbox == (10, 5, 40, 30)  # 1-based inclusive → 0-based exclusive
    assert by_id[2].bbox == (0, 0, 64, 48)  # the whole image
    assert set(labels.relations) == {Relation(1, 2), Relation(3, 1)}  # both one-sided edges
    assert by_id[3].grasps == (Grasp(25.0, 12.0, 10.0, 4.0, 0.0),)
    assert labels.status == "labeled"
    assert scene.provenance["splits"] == ["trainval"]
    assert validate_scene(out / "00001") == []
    assert not (out / "00001" / "depth.png").exists()


def test_vmrd_import_reports_every_bad_file_and_line(vmrd: Path, tmp_path):
    report = import_vmrd(vmrd, tmp_path / "scenes")
    text = "\n".join(str(p) for p in report.problems)
    assert report.exit_code == 1
    ann = vmrd / "Annotations"
    assert f"{ann / '00002.xml'}:" in text and "malformed XML" in text
    assert f"{ann / '00003.xml'}:" in text and "EntitiesForbidden" in text
    assert f"{ann / '00004.xml'}:" in text
    assert "cycle" in text and f"{ann / '00005.xml'}:" in text
    assert f"{ann / '00006.xml'}:" in text and "got 9" in text
    grasps = vmrd / "Grasps" / "00001.txt"
    assert f"{grasps}:2: 9 numbers" in text
    assert f"{grasps}:3: index" in text
    assert f"{vmrd / 'ImageSets' / 'Main' / 'test.txt'}:2: image id '00099'" in text
    # every problem names a file and a line: file:line: message
    for p in report.problems:
        assert str(p).startswith(f"{p.path}:{p.line}: ")
    # the malformed file's problem has the line of the error
    malformed = next(p for p in report.problems if p.path.name == "00002.xml")
    assert malformed.line >= 5


def test_hostile_xml_is_refused_fast(tmp_path: Path):
    bombs = {f"{k:05d}": BOMB for k in range(20)}
    root = write_vmrd(tmp_path / "VMRD", bombs)
    start = time.perf_counter()
    report = import_vmrd(root, tmp_path / "scenes")
    elapsed = time.perf_counter() - start
    assert len(report.problems) == 20 and not report.written
    assert elapsed < 5.0  # 20 files; a bomb is refused at its first entity declaration
    assert all("EntitiesForbidden" in p.message for p in report.problems)


def test_deeply_nested_and_oversized_xml_are_refused(tmp_path: Path):
    root = write_vmrd(tmp_path / "VMRD", {
        "deep": "<annotation>" + "<a>" * 100_000 + "</a>" * 100_000 + "</annotation>",
        "huge": "<annotation>" + " " * 5_000_000 + "</annotation>"})
    start = time.perf_counter()
    report = import_vmrd(root, tmp_path / "scenes")
    assert time.perf_counter() - start < 5.0
    messages = {p.path.stem: p.message for p in report.problems}
    assert "nested at most" in messages["deep"] and "at most" in messages["huge"]
    assert not report.written


def test_nothing_is_written_outside_out_and_existing_scenes_are_kept(vmrd: Path, tmp_path):
    out = tmp_path / "scenes"
    before = sorted(p for p in tmp_path.rglob("*") if out not in p.parents and p != out)
    import_vmrd(vmrd, out)
    after = sorted(p for p in tmp_path.rglob("*") if out not in p.parents and p != out)
    assert before == after
    (out / "00001" / "labels.json").write_text((out / "00001" / "labels.json").read_text())
    mtime = (out / "00001" / "labels.json").stat().st_mtime_ns
    again = import_vmrd(vmrd, out)
    assert again.written == [] and any("exists" in p.message for p in again.problems)
    assert (out / "00001" / "labels.json").stat().st_mtime_ns == mtime
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_vmrd_scene_opens_in_the_store(vmrd: Path, tmp_path):
    out = tmp_path / "scenes"
    import_vmrd(vmrd, out)
    scene, labels = Store(out).load("00001")
    assert scene.rgb().shape == (H, W, 3)
    with pytest.raises(Exception, match="RGB only"):
        scene.depth_m()


# -- grasp rectangles ------------------------------------------------------------------------
@pytest.mark.parametrize("theta", [0.0, 30.0, -45.0, 89.5, 90.0, -89.0])
def test_grasp_corners_round_trip(theta):
    g = Grasp(120.5, 80.25, 40.0, 12.5, theta)
    corners = grasp_to_corners(g)
    assert np.allclose((corners[0] + corners[2]) / 2, [g.cx, g.cy])
    assert math.isclose(np.linalg.norm(corners[1] - corners[0]), g.w)
    assert math.isclose(np.linalg.norm(corners[2] - corners[1]), g.h)
    assert corners_to_grasp(corners) == g


def test_corners_to_grasp_follows_the_reference_formula():
    corners = np.array([[10, 10], [20, 15], [18, 19], [8, 14]], float)
    g = corners_to_grasp(corners)
    assert g.cx == 14 and g.cy == 14.5
    assert math.isclose(g.w, math.hypot(10, 5), rel_tol=1e-6)
    assert math.isclose(g.h, math.hypot(2, 4), rel_tol=1e-6)
    assert math.isclose(g.theta_deg, math.degrees(math.atan(5 / 10)), abs_tol=1e-6)
    # p1 → p2 pointing left: atan folds the angle, the rectangle is the same
    flipped = corners_to_grasp(corners[[2, 3, 0, 1]])
    assert math.isclose(flipped.theta_deg, g.theta_deg, abs_tol=1e-6)


def test_fold_angle():
    assert fold_angle(180.0) == 0.0 and fold_angle(135.0) == -45.0 and fold_angle(-90.0) == 90.0
