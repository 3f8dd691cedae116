"""Checks a scene folder end to end and lists every problem (file, field, what was expected)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FormatError
from .native_format import LABELS_FILE, SCENE_FILE, load_labels, load_scene


@dataclass(frozen=True)
class Problem:
    path: Path
    field: str
    expected: str

    def __str__(self) -> str:
        return f"{self.path}: {self.field}: {self.expected}"

    @classmethod
    def from_error(cls, exc: FormatError) -> "Problem":
        return cls(exc.path, exc.field, exc.expected)


def validate_scene(folder: Path) -> list[Problem]:
    """All problems of one scene folder; an empty list means the scene is valid."""
    folder = Path(folder)
    try:
        scene = load_scene(folder)
    except FormatError as exc:
        return [Problem.from_error(exc)]
    problems: list[Problem] = []
    if scene.id != folder.name:
        problems.append(Problem(folder / SCENE_FILE, "id",
                                f"the folder name {folder.name!r}, got {scene.id!r}"))
    images = {}
    readers = [("rgb", scene.rgb), ("depth", scene.depth_mm), ("instances", scene.instances)]
    if not scene.has_depth:  # allowed for RGB-only sources; parse_scene checked the source
        readers.pop(1)
    for name, reader in readers:
        try:
            images[name] = reader()
        except FormatError as exc:
            problems.append(Problem.from_error(exc))
    depth = images.get("depth")
    if depth is not None and not np.any(depth):
        problems.append(Problem(scene.image_path("depth"), "values", "at least one depth reading"))
    try:
        labels = load_labels(folder, scene.camera)
    except FormatError as exc:
        return problems + [Problem.from_error(exc)]
    labels_path = folder / LABELS_FILE
    if labels.status != "unlabeled" and not labels.objects:
        problems.append(Problem(labels_path, "objects",
                                f"at least one object in a scene whose status is {labels.status!r}"))
    instances = images.get("instances")
    if instances is not None:
        present = set(np.unique(instances).tolist())
        for k, obj in enumerate(labels.objects):
            if obj.instance is not None and obj.instance not in present:
                problems.append(Problem(labels_path, f"objects[{k}].instance",
                                        f"a value present in instances.png, got {obj.instance}"))
    for k, obj in enumerate(labels.objects):
        for j, g in enumerate(obj.grasps):
            if not (0 <= g.cx < scene.camera.width and 0 <= g.cy < scene.camera.height):
                problems.append(Problem(labels_path, f"objects[{k}].grasps[{j}]",
                                        "a grasp centre inside the image"))
    return problems


def find_scenes(root: Path) -> tuple[list[Path], list[Problem]]:
    """Scene folders below ``root`` (itself a scene, or a folder of scenes), and problems with
    the layout (a non-empty sub-folder without scene.json, no scenes at all)."""
    root = Path(root)
    if not root.is_dir():
        return [], [Problem(root, "folder", "an existing folder of scenes")]
    if (root / SCENE_FILE).exists():
        return [root], []
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    scenes = [p for p in folders if (p / SCENE_FILE).exists()]
    problems = [Problem(p, SCENE_FILE, "a scene.json in every scene folder (it is missing)")
                for p in folders if p not in scenes and any(p.iterdir())]
    if not scenes and not problems:
        problems.append(Problem(root, "folder", "at least one scene folder with a scene.json"))
    return scenes, problems


def validate_folder(root: Path) -> tuple[int, list[Problem]]:
    """Validate every scene below ``root``: the number of scenes checked and all problems."""
    scenes, problems = find_scenes(root)
    for folder in scenes:
        problems.extend(validate_scene(folder))
    return len(scenes), problems
