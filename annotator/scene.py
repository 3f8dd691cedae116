"""The capture: camera, images and provenance of one scene. Never edited by the annotator."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FormatError


@dataclass(frozen=True)
class Camera:
    """Pinhole camera. ``K`` is 3×3; ``T_world_camera`` (4×4) maps OpenCV camera coordinates
    (x right, y down, z forward) to world coordinates (z up, table at z = 0)."""

    width: int
    height: int
    K: np.ndarray
    T_world_camera: np.ndarray
    depth_unit_m: float = 0.001

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K": np.asarray(self.K, dtype=float).tolist(),
            "T_world_camera": np.asarray(self.T_world_camera, dtype=float).tolist(),
            "depth_unit_m": float(self.depth_unit_m),
        }


IMAGE_NAMES = ("rgb", "depth", "instances")
DEFAULT_IMAGES = {"rgb": "rgb.png", "depth": "depth.png", "instances": "instances.png"}


@dataclass(frozen=True)
class Scene:
    """One RGB-D capture in the native format. Images are read on demand (``rgb()``, …) so a
    listing of thousands of scenes stays cheap."""

    id: str
    root: Path
    camera: Camera
    source: str = "capture"
    images: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_IMAGES))
    generator: dict[str, Any] = field(default_factory=dict)
    objects: list[dict[str, Any]] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)

    def image_path(self, name: str) -> Path | None:
        """Path of image ``name`` inside the scene folder, or None when the scene has none."""
        rel = self.images.get(name)
        if rel is None and name == "instances":
            rel = DEFAULT_IMAGES["instances"]  # a label file: the annotator may add it later
        if rel is None:
            return None
        return resolve_inside(self.root, rel, self.root / "scene.json", f"images.{name}")

    def rgb(self) -> np.ndarray:
        """(H, W, 3) uint8."""
        from .images import read_rgb

        return read_rgb(self._required("rgb"), self.camera)

    def depth_mm(self) -> np.ndarray:
        """(H, W) uint16 raw depth in ``depth_unit_m`` units, 0 = no reading."""
        from .images import read_depth

        return read_depth(self._required("depth"), self.camera)

    def depth_m(self) -> np.ndarray:
        """(H, W) float32 metres, 0 = no reading."""
        return self.depth_mm().astype(np.float32) * np.float32(self.camera.depth_unit_m)

    def instances(self) -> np.ndarray | None:
        """(H, W) uint16 instance ids (0 = background), or None for unlabelled captures."""
        from .images import read_instances

        path = self.image_path("instances")
        if path is None or not path.exists():
            return None
        return read_instances(path, self.camera)

    def _required(self, name: str) -> Path:
        path = self.image_path(name)
        if path is None:
            raise FormatError(self.root / "scene.json", f"images.{name}", "a file name")
        if not path.exists():
            raise FormatError(path, name, "an existing image file (it is missing)")
        return path


def resolve_inside(root: Path, rel: str, source: Path, field_name: str) -> Path:
    """Resolve ``rel`` against ``root`` and refuse anything that escapes the folder."""
    if not isinstance(rel, str) or not rel:
        raise FormatError(source, field_name, "a relative file name inside the scene folder")
    root_resolved = root.resolve()
    path = (root / rel).resolve()
    if path != root_resolved and root_resolved not in path.parents:
        raise FormatError(source, field_name, f"a file inside the scene folder, not {rel!r}")
    return path
