"""Procedural shapes and the mesh cache."""
from __future__ import annotations

import numpy as np
import pybullet as p
import trimesh

from sim import mesh_cache, world
from sim.catalog import ObjectSpec
from sim.shapes import bowl, parts_mesh, parts_volume, shape_parts
from sim.world import Pose


def test_cache_falls_back_to_the_temp_folder_when_home_is_not_writable(tmp_path, monkeypatch):
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x")
    monkeypatch.delenv(mesh_cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(not_a_folder))
    monkeypatch.setattr(mesh_cache.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    assert mesh_cache.cache_dir().parent == tmp_path / "tmp"


def test_cached_meshes_are_deterministic_and_written_once(tmp_path, monkeypatch):
    monkeypatch.setenv(mesh_cache.ENV_VAR, str(tmp_path))
    parts = shape_parts("mug", {"radius": 0.04, "height": 0.09, "wall": 0.005})
    calls = []

    def build() -> trimesh.Trimesh:
        calls.append(1)
        return parts_mesh(parts)

    first = mesh_cache.cached_obj("mug", {"r": 1}, build)
    data = first.read_bytes()
    first.unlink()
    again = mesh_cache.cached_obj("mug", {"r": 1}, build)
    assert again.read_bytes() == data and len(calls) == 2
    mesh_cache.cached_obj("mug", {"r": 1}, build)
    assert len(calls) == 2  # served from the cache


def test_visual_mesh_matches_the_collision_parts():
    parts = bowl(0.08, 0.05, 0.006)
    mesh = parts_mesh(parts)
    assert np.isclose(mesh.volume, parts_volume(parts), rtol=0.02)  # 32-facet cylinders
    lo, hi = mesh.bounds
    assert np.isclose(hi[0] - lo[0], 0.16, atol=0.004)  # rim diameter


def test_a_ball_stays_in_a_bowl(tmp_path, monkeypatch):
    """The bowl is concave as a compound of convex slabs, so it holds what is put into it."""
    monkeypatch.setenv(mesh_cache.ENV_VAR, str(tmp_path))
    client = world.connect()
    try:
        world.reset_world(client)
        bowl_spec = ObjectSpec("bowl", "t", {"kind": "procedural", "shape": "bowl", "params": {
            "radius": 0.08, "height": 0.05, "wall": 0.006}}, 1.0, (1, 1, 1, 1), 0.3)
        ball_spec = ObjectSpec("ball", "t", {"kind": "procedural", "shape": "sphere",
                                             "params": {"radius": 0.02}}, 1.0, (1, 0, 0, 1), 0.05)
        b = world.spawn_object(client, bowl_spec, Pose((0, 0, 0.03), (0, 0, 0, 1)))
        ball = world.spawn_object(client, ball_spec, Pose((0.03, 0, 0.08), (0, 0, 0, 1)))
        world.settle(client, [b, ball])
        x, y, z = p.getBasePositionAndOrientation(ball, physicsClientId=client)[0]
        assert np.hypot(x, y) < 0.05 and 0.0 < z < 0.05
    finally:
        p.disconnect(client)
