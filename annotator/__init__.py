"""StackLens domain core: scenes, labels, relation graphs, geometry and storage.

Imports nothing of ours and no torch or pybullet, so every other package can depend on it.
"""
from .errors import FormatError, RelationError
from .geometry import (Box3D, bbox_from_mask, centroid, depth_to_points_camera,
                       depth_to_points_world, gravity_aligned_box, object_points, transform_points)
from .labels import STATUSES, Grasp, LabeledObject, Labels, Relation
from .native_format import (LABELS_SCHEMA, SCENE_SCHEMA, load_labels, load_scene, save_labels,
                            write_scene)
from .relation_graph import CHILD, FATHER, NOREL, RelationGraph
from .scene import Camera, Scene
from .store import SceneSummary, Store

__all__ = [
    "Box3D", "CHILD", "Camera", "FATHER", "FormatError", "Grasp", "LABELS_SCHEMA", "LabeledObject",
    "Labels", "NOREL", "Relation", "RelationError", "RelationGraph", "SCENE_SCHEMA", "Scene",
    "SceneSummary", "STATUSES", "Store", "bbox_from_mask", "centroid", "depth_to_points_camera",
    "depth_to_points_world", "gravity_aligned_box", "load_labels", "load_scene", "object_points",
    "save_labels", "transform_points", "write_scene",
]

from .validation import Problem, find_scenes, validate_folder, validate_scene  # noqa: E402

__all__ += ["Problem", "find_scenes", "validate_folder", "validate_scene"]

from . import edits  # noqa: E402
from .history import EditorEvent, ExternalChangeError, SceneEditor  # noqa: E402

__all__ += ["EditorEvent", "ExternalChangeError", "SceneEditor", "edits"]
