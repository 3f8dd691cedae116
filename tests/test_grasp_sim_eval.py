"""``stacklens eval grasps --sim`` on one generated isolated scene, and where the pads close."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from app.grasp_sim_eval import closing_centre
from models.grasp_pose import GripperPose


def _pose(z: float) -> GripperPose:
    return GripperPose(np.array([0.1, 0.0, z]), np.array([0.0, 0.0, -1.0]),
                       np.array([1.0, 0.0, 0.0]), 0.0, 0.05, 0.01)


def test_pads_close_inside_the_object_along_the_line_of_sight():
    above = np.array([0.1, 0.0, 1.0])
    half = lambda pose, eye: closing_centre(pose, eye, height_share=0.5, clearance_m=0.015)  # noqa: E731
    assert np.allclose(half(_pose(0.10), above), [0.1, 0.0, 0.05])  # half the height
    assert np.allclose(half(_pose(0.02), above), [0.1, 0.0, 0.015])  # tips clear the table
    assert np.allclose(half(_pose(0.01), above), [0.1, 0.0, 0.01])  # thin: as seen
    oblique = np.array([-0.9, 0.0, 1.1])  # looking down at 45°: the centre lies beyond
    assert np.allclose(half(_pose(0.10), oblique), [0.15, 0.0, 0.05])
    assert np.allclose(closing_centre(_pose(0.10), oblique), [0.12, 0.0, 0.08])  # defaults


def _stacklens(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent.parent)}
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True,
                          text=True, env=env, timeout=300)


def test_eval_grasps_sim_on_an_isolated_scene(tmp_path: Path):
    data = tmp_path / "isolated"
    gen = _stacklens("generate", "--out", str(data), "--n", "1", "--objects", "1", "1",
                     "--split", "test", "--seed", "5")
    assert gen.returncode == 0, gen.stderr
    out = tmp_path / "sim.json"
    run = _stacklens("eval", "grasps", "--data", str(data), "--sim", "--json", str(out))
    assert run.returncode == 0, run.stderr
    metrics = json.loads(out.read_text())
    assert metrics["n"] == 1 and metrics["n_scenes"] == 1
    assert metrics["sim_success"] in (0.0, 1.0)
    assert metrics["successes"] + sum(metrics["failures"].values()) == 1
    assert metrics["sim_success_fitted"] in (0.0, 1.0)  # the same grasps fitted to the hand
    assert metrics["successes_fitted"] + sum(metrics["failures_fitted"].values()) == 1
    assert metrics["graspable"] is None  # generated without grasp labels
    [row] = metrics["by_category"].values()
    assert row["n"] == 1 and row["fitted"] == metrics["successes_fitted"]
    assert "simulated top-1 grasp success" in run.stdout and "fitted to the hand" in run.stdout


def test_rectangle_vs_sim_counts_each_case():
    from app.grasp_sim_eval import RectangleVsSim

    table = RectangleVsSim()
    for matched, held in [(True, True), (True, True), (True, False), (False, True)]:
        table.add(matched, held)
    assert table.to_dict() == {"matched_held": 2, "matched_dropped": 1, "missed_held": 1,
                               "missed_dropped": 0}


def test_eval_grasps_sim_sets_the_rectangles_beside_the_simulation(tmp_path: Path):
    data = tmp_path / "labelled"
    gen = _stacklens("generate", "--out", str(data), "--n", "2", "--objects", "1", "1",
                     "--split", "test", "--seed", "2", "--grasps", "--per-object", "4")
    assert gen.returncode == 0, gen.stderr
    out = tmp_path / "sim.json"
    run = _stacklens("eval", "grasps", "--data", str(data), "--sim", "--json", str(out))
    assert run.returncode == 0, run.stderr
    metrics = json.loads(out.read_text())
    assert metrics["graspable"] == 2  # two boxes the hand can hold
    for name in ("top1", "fitted"):
        row = metrics["rectangle_vs_sim"][name]
        assert sum(row.values()) == metrics["graspable"]
    assert "rectangle metric against the simulation (top1)" in run.stdout
