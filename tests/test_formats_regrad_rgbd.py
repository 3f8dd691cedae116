"""REGRAD v2 and RGB-D capture import on small analytic fixtures (ray-cast boxes on a table, so
the true depth, masks and world frame are known)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from annotator import (Camera, Relation, bbox_from_mask, depth_to_points_world, load_labels,
                       load_scene, validate_scene)
from annotator.formats import import_regrad, import_rgbd
from annotator.formats.regrad import FOCAL
from annotator.images import write_png_atomic
from scene_factory import look_at, ray_cast, stacked_boxes

W, H = 160, 120  # REGRAD's 1280×960 scaled by 1/8


def small_camera(eye=(0.55, -0.25, 0.6), target=(0.0, 0.0, 0.05), focal=FOCAL / 8) -> Camera:
    K = np.array([[focal, 0, W / 2], [0, focal, H / 2], [0, 0, 1.0]])
    return Camera(W, H, K, look_at(np.asarray(eye, float), np.asarray(target, float)))


def assert_same_heights(scene_dir: Path, true_camera: Camera, depth_m: np.ndarray, tol=0.003):
    """Both frames put the table at z = 0 with z up, so every pixel has the same height."""
    scene = load_scene(scene_dir)
    truth, flat_t = depth_to_points_world(depth_m, true_camera)
    got, flat_g = depth_to_points_world(scene.depth_m(), scene.camera)
    assert np.array_equal(flat_t, flat_g)
    assert np.abs(got[:, 2] - truth[:, 2]).max() < tol
    eye = scene.camera.T_world_camera[:3, 3]
    assert abs(eye[2] - true_camera.T_world_camera[2, 3]) < tol  # camera height above the table


# -- REGRAD ----------------------------------------------------------------------------------
NAMES = {1: "box", 2: "book", 3: "box", 4: "block"}
SYNSETS = {"box": "02876657", "book": "02871439", "block": "03337140"}


def write_regrad(root: Path) -> tuple[Path, Camera, np.ndarray]:
    camera = small_camera()
    boxes, _ = stacked_boxes(4)
    depth, inst, rgb = ray_cast(camera, boxes)
    seg = np.where(inst > 0, inst.astype(np.int64) * 10 + 1, 0)
    table = (depth > 0) & (inst == 0)
    seg[table] = 255
    for sub in ("RGBImages", "DepthImages", "SegmentationImages"):
        (root / sub).mkdir(parents=True)
    objects_view = []
    for k in range(1, 6):
        bbox = bbox_from_mask(inst == k) if k <= 4 else None
        name = NAMES.get(k, "mug")
        objects_view.append({
            "model_name": name, "category": SYNSETS.get(name, "03797390"), "obj_id": 10 * k + 1,
            "6D_pose": [0, 0, 0, 0, 0, 0, 1], "parent_list": [], "scale": 1.0,
            "bbox": None if bbox is None else [bbox[0], bbox[1], bbox[2] - 1, bbox[3] - 1],
        })
    tree = {"box-1": [], "book-2": ["box-1"], "box-3": ["book-2"], "block-4": [], "mug-5": ["box-1"]}
    for scene, views in (("0001", ("1", "2")), ("0002", ("1",))):
        for view in views:
            stem = f"{scene}_{view}"
            Image.fromarray(rgb).save(root / "RGBImages" / f"{stem}.jpg", quality=95)
            Image.fromarray(seg.astype(np.uint8)).save(root / "SegmentationImages" / f"{stem}.png")
            if (scene, view) != ("0001", "2"):  # that view's depth is missing
                write_png_atomic(root / "DepthImages" / f"{stem}.png",
                                 np.round(depth * 1000).astype(np.uint16))
    objects = {"0001": {"1": objects_view, "2": objects_view}, "0002": {"1": objects_view}}
    mrts = {"0001": {"1": tree, "2": tree}, "0002": tree}  # by view, or one tree per scene
    (root / "objects.json").write_text(json.dumps(objects))
    (root / "mrts.json").write_text(json.dumps(mrts))
    return root, camera, depth


def test_regrad_import_one_scene_per_view(tmp_path: Path):
    src, camera, depth = write_regrad(tmp_path / "train")
    out = tmp_path / "scenes"
    report = import_regrad(src, out)
    assert sorted(report.written) == ["0001-1", "0002-1"]
    assert report.exit_code == 1
    assert any("0001_2" in str(p) and "DepthImages" in str(p) for p in report.problems)
    for scene_id in report.written:
        folder = out / scene_id
        assert validate_scene(folder) == []
        scene = load_scene(folder)
        labels = load_labels(folder, scene.camera)
        assert scene.source == "regrad" and scene.provenance["view"] == scene_id[-1]
        assert np.allclose(scene.camera.K, camera.K)
        assert [o.id for o in labels.objects] == [1, 2, 3, 4]  # the mug (5) is not visible
        assert [o.category for o in labels.objects] == ["box", "book", "box", "block"]
        # the mug's relation went with it; the rest is the tower
        assert set(labels.relations) == {Relation(2, 1), Relation(3, 2)}
        inst = scene.instances()
        _, true_inst, _ = ray_cast(camera, stacked_boxes(4)[0])
        for o in labels.objects:
            assert o.instance == o.id
            assert np.array_equal(inst == o.instance, true_inst == o.id)
            assert o.bbox == bbox_from_mask(true_inst == o.id)  # inclusive box → exclusive
        assert_same_heights(folder, camera, scene.depth_m())


def test_regrad_bad_json_is_a_usage_error(tmp_path: Path):
    src, _, _ = write_regrad(tmp_path / "train")
    (src / "objects.json").write_text('{"0001": ')
    with pytest.raises(Exception, match="objects.json: line 1"):
        import_regrad(src, tmp_path / "scenes")
    assert not (tmp_path / "scenes").exists()


# -- RGB-D capture ---------------------------------------------------------------------------
def write_capture(root: Path, n_frames: int, depth_scale: float = 1000.0, flat_frame: int = -1
                  ) -> tuple[Path, list[Camera], list[np.ndarray]]:
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    boxes, _ = stacked_boxes(3)
    cameras, depths = [], []
    for k in range(n_frames):
        camera = small_camera(eye=(0.5 * np.cos(0.3 * k), 0.5 * np.sin(0.3 * k) - 0.2, 0.55))
        depth, _, rgb = ray_cast(camera, boxes)
        if k == flat_frame:
            depth[:] = 0  # the sensor saw nothing: no plane
        Image.fromarray(rgb).save(root / "color" / f"{k:06d}.jpg", quality=95)
        write_png_atomic(root / "depth" / f"{k:06d}.png",
                         np.round(depth * depth_scale).astype(np.uint16))
        cameras.append(camera)
        depths.append(depth)
    K = cameras[0].K
    (root / "camera_intrinsic.json").write_text(json.dumps({
        "width": W, "height": H, "intrinsic_matrix": K.T.reshape(-1).tolist()}))  # column-major
    return root, cameras, depths


def test_rgbd_import_finds_the_table_and_puts_z_up(tmp_path: Path):
    src, cameras, depths = write_capture(tmp_path / "capture", 3, depth_scale=4000.0)
    out = tmp_path / "scenes"
    report = import_rgbd(src, out, depth_scale=4000.0)
    assert report.exit_code == 0 and not report.warnings
    assert report.written == [f"capture-{k:06d}" for k in range(3)]
    for k, scene_id in enumerate(report.written):
        folder = out / scene_id
        assert validate_scene(folder) == []
        scene = load_scene(folder)
        assert scene.camera.depth_unit_m == pytest.approx(1 / 4000)
        assert np.allclose(scene.camera.K, cameras[k].K)
        assert load_labels(folder).objects == ()  # unlabelled
        assert_same_heights(folder, cameras[k], scene.depth_m())


def test_rgbd_every_and_a_frame_without_plane(tmp_path: Path):
    src, _, _ = write_capture(tmp_path / "cap", 5, flat_frame=2)
    report = import_rgbd(src, tmp_path / "scenes", every=2)
    assert report.written == ["cap-000000", "cap-000002", "cap-000004"]
    assert report.exit_code == 0
    assert len(report.warnings) == 1 and "no table plane" in report.warnings[0].message
    scene = load_scene(tmp_path / "scenes" / "cap-000002")
    assert np.allclose(scene.camera.T_world_camera, np.eye(4))


def test_rgbd_bad_frames_are_skipped_with_the_file_named(tmp_path: Path):
    src, _, _ = write_capture(tmp_path / "cap", 3)
    (src / "depth" / "000001.png").unlink()
    Image.fromarray(np.zeros((10, 10, 3), np.uint8)).save(src / "color" / "000002.png")
    (src / "color" / "000002.jpg").unlink()
    report = import_rgbd(src, tmp_path / "scenes")
    assert report.written == ["cap-000000"]
    text = "\n".join(map(str, report.problems))
    assert f"{src / 'color' / '000001.jpg'}:0: a depth image" in text
    assert f"{src / 'color' / '000002.png'}:0: {W}×{H} pixels" in text


def test_rgbd_importer_keeps_open3d_out_of_annotator_import():
    import subprocess
    import sys

    code = ("import sys, annotator, annotator.formats; "
            "assert 'open3d' not in sys.modules and 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)

