"""PyBullet simulation: the object catalog, stacked-scene generation, rendering and
physics-derived support labels. Imports ``annotator`` (never ``app`` or ``models``, no torch).
"""
from .camera import View, look_at, sample_view
from .catalog import (CATEGORIES, SPLITS, Category, ObjectSpec, category, sample_object,
                      variants_by_split)
from .dataset import generate_dataset
from .generate import SceneResult, generate_scene, make_scene, scene_id
from .physics_labels import break_cycles, removal_dependencies, support_relations
from .rebuild import rebuild_world, scene_lighting, scene_view
from .render import Frame, Lighting, render
from .report import GenerationReport, PairCounts, SceneStats, pair_counts
from .world import Pose, connect, reset_world, settle, spawn_object

__all__ = [
    "CATEGORIES", "Category", "Frame", "GenerationReport", "Lighting", "ObjectSpec", "PairCounts",
    "Pose", "SPLITS", "SceneResult", "SceneStats", "View", "break_cycles", "category", "connect",
    "generate_dataset", "generate_scene", "look_at", "make_scene", "pair_counts", "rebuild_world",
    "removal_dependencies", "render", "reset_world", "sample_object", "sample_view",
    "scene_id", "scene_lighting", "scene_view", "settle", "spawn_object", "support_relations",
    "variants_by_split",
]
