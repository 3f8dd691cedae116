"""The 3D-shape layers through the probe client: batched voxel nodes, toggles, sources, object
choice, and clear notes for objects without a usable partial view."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from annotator import Store
from app.server import StackLensApp
from app.shape_view import build_shape_view, shape_cache
from models.shape_nets import ShapeNetConfig, build_shape_net
from models.shape_stage import ShapeStage
from scene_factory import make_box_scene

torch.set_num_threads(1)
SAMPLE = Path(__file__).parent.parent / "sample_scenes" / "test-s2-00003"


def tiny_stage() -> ShapeStage:
    torch.manual_seed(0)
    nets = [build_shape_net(ShapeNetConfig(kind=k, widths=(4, 8))).eval()
            for k in ("completion", "areas")]
    return ShapeStage(*nets)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("shape-scenes")
    shutil.copytree(SAMPLE, root / "a-sample")
    # two objects keep the test quick (each is voxelised from its mesh)
    labels = json.loads((root / "a-sample" / "labels.json").read_text())
    labels["objects"] = labels["objects"][:2]
    keep = {o["id"] for o in labels["objects"]}
    labels["relations"] = [r for r in labels["relations"] if {r["child"], r["parent"]} <= keep]
    (root / "a-sample" / "labels.json").write_text(json.dumps(labels))
    box = make_box_scene(root, n_objects=3, scene_id="b-boxes")
    # one object reduced to a single pixel: its mask still exists, its shape cannot
    import PIL.Image

    from annotator.images import write_png_atomic

    inst = np.array(PIL.Image.open(box / "instances.png"))
    keep = np.argwhere(inst == 3)[0]
    inst[inst == 3] = 0
    inst[tuple(keep)] = 3
    write_png_atomic(box / "instances.png", inst.astype(np.uint16))
    return root


@pytest.fixture(scope="module")
def app(scenes: Path):
    shape_cache(Store(scenes), stage_factory=tiny_stage)  # the tabs share this cache
    stacklens = StackLensApp(scenes, port=0)
    yield stacklens
    stacklens.stop()


def _batched(probe, name, start=0):
    return probe.wait_for(lambda m: m.type == "BatchedMeshesMessage"
                          and m.fields.get("name") == name, start=start, timeout=120)


def test_voxel_layers_are_one_batched_node_each(tab):
    probe, session = tab
    assert session.current_key == "a-sample"
    start = len(probe.messages())
    session.shape.set_layer("partial", True).result(timeout=300)
    _batched(probe, "/shape/partial", start)
    _batched(probe, "/shape/completed", start)
    view = session.shape.layers.view
    n_voxels = sum(len(o.partial.centers) for o in view.objects["prediction"] if o.partial)
    node = session.shape.layers.node("partial")
    assert node.visible and len(node.batched_positions) == n_voxels > 0
    assert not session.shape.layers.node("completed").visible  # sent, but toggled off
    session.shape.set_layer("completed", True)
    assert session.shape.layers.node("completed").visible
    session.shape.set_layer("partial", False)
    assert not session.shape.layers.node("partial").visible


def test_labels_show_the_true_solid_and_pca_axes(tab):
    probe, session = tab
    session.shape.set_layer("axes", True).result(timeout=300)
    session.shape.set_source("labels")
    view = session.shape.layers.view
    truth = [o for o in view.objects["labels"] if o.completed is not None]
    assert truth, "a generated scene has true solids"
    completed = session.shape.layers.node("completed")
    assert len(completed.batched_positions) == sum(len(o.completed.centers) for o in truth)
    axes = session.shape.layers.node("axes")
    assert axes is not None and axes.visible
    probe.sync(session.client)  # everything sent so far has arrived
    labels = [m for m in probe.messages() if m.type == "LabelMessage"
              and m.fields.get("name", "").startswith("/shape/axes/")]
    assert labels and any("wrist" in m.fields["props"]["text"]
                          or "ill-defined" in m.fields["props"]["text"] for m in labels)
    session.shape.set_source("prediction")


def test_object_choice_draws_one_object(tab):
    _, session = tab
    session.shape.set_layer("partial", True).result(timeout=300)
    everything = len(session.shape.layers.node("partial").batched_positions)
    first = session.shape.object.options[1]
    session.shape.set_object(first)
    one = len(session.shape.layers.node("partial").batched_positions)
    assert 0 < one < everything
    session.shape.set_object("All objects")
    assert len(session.shape.layers.node("partial").batched_positions) == everything


def test_unusable_objects_get_a_clear_note(tab):
    probe, session = tab
    assert session.show("b-boxes")
    session.shape.set_layer("partial", True)
    session.shape.pending.result(timeout=300)
    view = session.shape.layers.view
    assert view.key == "b-boxes"
    notes = {o.object_id: o.notes for o in view.objects["prediction"]}
    assert any("1 finite depth point" in n for n in notes[3])
    assert "1 finite depth point" in session.shape.status.content
    # the box scene's objects are not simulator assets: the labels say so, without a crash
    label_notes = [n for o in view.objects["labels"] for n in o.notes]
    assert any("cannot rebuild" in n or "no true shape" in n for n in label_notes)
    session.show("a-sample")


def test_build_shape_view_without_instances(scenes: Path, tmp_path: Path):
    shutil.copytree(scenes / "b-boxes", tmp_path / "c")
    (tmp_path / "c" / "instances.png").unlink()
    scene, labels = Store(tmp_path).load("c")
    view = build_shape_view("c", scene, labels, tiny_stage())
    assert "no instance masks" in view.messages["prediction"]


def test_grasp_layers_draw_grippers_and_rectangles(tab):
    probe, session = tab
    start = len(probe.messages())
    session.shape.set_layer("gripper", True).result(timeout=300)
    probe.wait_for(lambda m: m.type == "LineSegmentsMessage"
                   and m.fields.get("name") == "/shape/gripper", start=start, timeout=120)
    layers = session.shape.layers
    predicted = layers.view.grasps["prediction"]  # the bundled ensemble's
    assert {g.object_id for g in predicted if g.rank == 0} == {1, 2}  # a top-1 grasp each
    posed = [g for g in predicted if g.pose is not None]
    node = layers.node("gripper")
    assert node.visible and node.points.shape == (5 * len(posed), 2, 3)
    tip = posed[0].pose.position - 0.5 * posed[0].pose.opening_m * posed[0].pose.closing
    assert np.allclose(node.points[0, 0], tip, atol=1e-5)  # the first finger's tip
    assert "top grasp q" in session.shape.status.content

    assert not session.shape.grasp_image.visible
    session.shape.set_layer("rectangles", True)
    assert session.shape.grasp_image.visible
    assert layers.grasp_image.shape == layers.view.rgb.shape
    assert not np.array_equal(layers.grasp_image, layers.view.rgb)  # rectangles drawn on it

    session.shape.set_source("labels")  # the simulated label grasps, posed from their contacts
    labelled = [g for g in layers.view.grasps["labels"] if g.pose is not None]
    assert labelled and layers.node("gripper").points.shape == (5 * len(labelled), 2, 3)
    session.shape.set_object("#2")
    assert {g.object_id for g in labelled} == {2} or layers.node("gripper") is not None
    session.shape.set_object("#1")  # object 1 has no labelled grasp: no gripper, plain image
    assert layers.node("gripper") is None
    assert np.array_equal(layers.grasp_image, layers.view.rgb)
    session.shape.set_object("All objects")
    session.shape.set_source("prediction")
    session.shape.set_layer("rectangles", False)
    assert not session.shape.grasp_image.visible


def test_grasp_area_cubes_stand_out_of_the_completed_shape():
    """The area lies on the completed voxels' surface: its cubes are drawn larger than a voxel,
    the completed ones smaller, so that the area shows with both layers on."""
    from app.shape_layers import layer_instances
    from app.shape_view import ObjectShapeView, Voxels

    cube = np.zeros((1, 3), np.float32)
    obj = ObjectShapeView(1, completed=Voxels(cube, np.ones(1, np.float32), 0.01),
                          area=Voxels(cube, np.ones(1, np.float32), 0.01))
    _, completed, _ = layer_instances((obj,), "completed")
    _, area, colors = layer_instances((obj,), "areas")
    assert completed[0] < 0.01 < area[0] and colors.shape == (1, 3)
