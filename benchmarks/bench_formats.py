"""Benchmark the dataset formats: VMRD import, hostile XML refusal, VMRD / COCO export, RGB-D
import (RANSAC table plane) and agreement. Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_formats.py              # 200 VMRD files, 10 RGB-D frames
    .venv/bin/python benchmarks/bench_formats.py --vmrd 1000 --frames 30
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the analytic box scenes of the test suite

from annotator.formats import export_coco, export_vmrd, import_rgbd, import_vmrd  # noqa: E402
from annotator.images import write_png_atomic  # noqa: E402
from machine import describe  # noqa: E402
from models.agreement import agreement  # noqa: E402
from scene_factory import default_camera, ray_cast, stacked_boxes  # noqa: E402

W, H = 640, 480


def _vmrd_folder(root: Path, n: int, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    for sub in ("Annotations", "JPEGImages", "Grasps", "ImageSets/Main"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    # a photo-like image: the ray-cast box scene with sensor noise (pure noise would make PNG
    # encoding, not the conversion, the thing measured)
    _, _, rgb = ray_cast(default_camera(), stacked_boxes(5)[0])
    noisy = np.clip(rgb + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
    image = Image.fromarray(noisy)
    for k in range(n):
        image_id = f"{k:05d}"
        objects, grasps = [], []
        m = int(rng.integers(2, 6))
        for i in range(1, m + 1):
            x1, y1 = int(rng.integers(1, W - 100)), int(rng.integers(1, H - 100))
            father = f"<num>{i - 1}</num>" if i > 1 else ""  # a chain, father side only
            objects.append(f"<object><name>box</name><bndbox><xmin>{x1}</xmin><ymin>{y1}</ymin>"
                           f"<xmax>{x1 + 80}</xmax><ymax>{y1 + 60}</ymax></bndbox>"
                           f"<index>{i}</index><father>{father}</father><children/></object>")
            cx, cy = x1 + 40, y1 + 30
            grasps.append(f"{cx - 10} {cy - 3} {cx + 10} {cy - 3} {cx + 10} {cy + 3} {cx - 10} "
                          f"{cy + 3} {i}")
        (root / "Annotations" / f"{image_id}.xml").write_text(
            f"<annotation><size><width>{W}</width><height>{H}</height></size>"
            + "".join(objects) + "</annotation>")
        (root / "Grasps" / f"{image_id}.txt").write_text("\n".join(grasps) + "\n")
        image.save(root / "JPEGImages" / f"{image_id}.jpg", quality=90)
    (root / "ImageSets" / "Main" / "trainval.txt").write_text(
        "".join(f"{k:05d}\n" for k in range(n)))
    return root


def _hostile(root: Path) -> dict[str, str]:
    laughs = "".join(f'<!ENTITY l{i} "{("&l" + str(i - 1) + ";") * 10}">' for i in range(1, 10))
    return {
        "billion-laughs": f'<?xml version="1.0"?><!DOCTYPE a [<!ENTITY l0 "lol">{laughs}]>'
                          "<annotation><object><name>&l9;</name></object></annotation>",
        "quadratic-blowup": f'<?xml version="1.0"?><!DOCTYPE a [<!ENTITY x "{"x" * 100_000}">]>'
                            f"<annotation>{'&x;' * 10_000}</annotation>",
        "external-entity": '<?xml version="1.0"?><!DOCTYPE a [<!ENTITY s SYSTEM '
                           '"file:///etc/passwd">]><annotation>&s;</annotation>',
        "deep-nesting-100k": "<annotation>" + "<a>" * 100_000 + "</a>" * 100_000 + "</annotation>",
        "oversized-5MB": "<annotation>" + " " * 5_000_000 + "</annotation>",
        "truncated": "<annotation><object><name>box</name>",
    }


def _capture(root: Path, n: int) -> Path:
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    boxes, _ = stacked_boxes(5)
    for k in range(n):
        a = 0.2 * k
        camera = default_camera(eye=(0.6 * np.cos(a), 0.6 * np.sin(a) - 0.1, 0.6))
        depth, _, rgb = ray_cast(camera, boxes)
        Image.fromarray(rgb).save(root / "color" / f"{k:06d}.jpg", quality=90)
        write_png_atomic(root / "depth" / f"{k:06d}.png", np.round(depth * 1000).astype(np.uint16))
    (root / "camera_intrinsic.json").write_text(json.dumps(
        {"width": W, "height": H, "intrinsic_matrix": camera.K.T.reshape(-1).tolist()}))
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vmrd", type=int, default=200, help="VMRD annotation files")
    parser.add_argument("--frames", type=int, default=10, help="RGB-D frames")
    args = parser.parse_args()
    print(f"machine: {describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = _vmrd_folder(tmp / "VMRD", args.vmrd)
        t = time.perf_counter()
        report = import_vmrd(src, tmp / "native")
        dt = time.perf_counter() - t
        print(f"import vmrd: {len(report.written)} images ({W}×{H}, 2–5 objects, grasps) in "
              f"{dt:.2f} s = {dt / max(len(report.written), 1) * 1000:.1f} ms/image, "
              f"{len(report.problems)} problems")

        bad = tmp / "BAD"
        (bad / "Annotations").mkdir(parents=True)
        (bad / "JPEGImages").mkdir()
        for name, text in _hostile(bad).items():
            (bad / "Annotations" / f"{name}.xml").write_text(text)
            Image.new("RGB", (8, 8)).save(bad / "JPEGImages" / f"{name}.jpg")
        for name in _hostile(bad):
            one = tmp / f"one-{name}"
            (one / "Annotations").mkdir(parents=True)
            (one / "JPEGImages").mkdir()
            (bad / "Annotations" / f"{name}.xml").rename(one / "Annotations" / f"{name}.xml")
            (bad / "JPEGImages" / f"{name}.jpg").rename(one / "JPEGImages" / f"{name}.jpg")
            t = time.perf_counter()
            report = import_vmrd(one, tmp / f"out-{name}")
            dt = time.perf_counter() - t
            verdict = (f"skipped: {report.problems[0].message[:70]}" if report.problems
                       else "imported (harmless)")
            print(f"hostile xml {name:18s} {dt * 1000:7.1f} ms  {verdict}")

        for fmt, export in (("vmrd", export_vmrd), ("coco", export_coco)):
            for label, scenes in (("vmrd-imported", tmp / "native"),
                                  ("sample_scenes", ROOT / "sample_scenes")):
                t = time.perf_counter()
                report = export(scenes, tmp / f"export-{fmt}-{label}")
                dt = time.perf_counter() - t
                print(f"export {fmt}: {len(report.written)} {label} scenes in {dt:.2f} s = "
                      f"{dt / max(len(report.written), 1) * 1000:.1f} ms/scene")

        capture = _capture(tmp / "capture", args.frames)
        t = time.perf_counter()
        import open3d  # noqa: F401  (the importer loads it on its first frame)

        print(f"open3d import (once per process): {time.perf_counter() - t:.2f} s")
        t = time.perf_counter()
        report = import_rgbd(capture, tmp / "frames")
        dt = time.perf_counter() - t
        print(f"import rgbd: {len(report.written)} frames ({W}×{H}) in {dt:.2f} s = "
              f"{dt / max(len(report.written), 1) * 1000:.0f} ms/frame (RANSAC plane, stride 4), "
              f"{len(report.warnings)} without plane")

        t = time.perf_counter()
        result = agreement(ROOT / "sample_scenes", ROOT / "sample_scenes").to_dict()
        dt = time.perf_counter() - t
        print(f"agreement: {result['n_scenes']} sample scenes against themselves in {dt:.2f} s "
              f"(pair agreement {result['pair_agreement']:.2f})")


if __name__ == "__main__":
    main()
