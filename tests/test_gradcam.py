"""Grad-CAM: the core on a hand-made feature map whose answer is known, and the relation
heat map of the bundled heads on an analytic scene."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from annotator import Store
from models.gradcam import grad_cam, pair_gradcam, square_crop, union_views
from models.pipeline import Pipeline
from scene_factory import make_box_scene


def test_grad_cam_finds_the_region_the_score_depends_on():
    # channel 1 is active only in the top-left quarter and the score reads channel 1 alone:
    # the map must light up there and nowhere else; channel 0 (ignored) adds nothing
    a = torch.zeros(1, 2, 8, 8)
    a[0, 0] = 1.0
    a[0, 1, :4, :4] = 2.0
    a.requires_grad_(True)
    score = (a[0, 1] * 3.0).sum()
    (g,) = torch.autograd.grad(score, [a])
    cam = grad_cam([a.detach()], [g], (16, 16))
    assert cam.shape == (16, 16) and float(cam.max()) == pytest.approx(1.0)
    assert float(cam[:6, :6].min()) > 0.9 and float(cam[10:, 10:].max()) == 0.0


def test_grad_cam_of_a_score_that_only_falls_is_empty():
    a = torch.ones(1, 1, 4, 4, requires_grad=True)
    (g,) = torch.autograd.grad(-a.sum(), [a])
    assert float(grad_cam([a.detach()], [g], (4, 4)).max()) == 0.0


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("gradcam")
    make_box_scene(root, n_objects=4, scene_id="tower")
    return Store(root).load("tower")


@pytest.mark.parametrize("head", ["vmrn", "gsaged"])
def test_pair_heatmap_of_the_bundled_heads(box_scene, head):
    torch.set_num_threads(1)
    scene, labels = box_scene
    pipeline = Pipeline(detector=None, relations=head)
    boxes = np.array([o.bbox for o in labels.objects], float)
    result = pair_gradcam(pipeline, scene, boxes, 0, 1, [o.instance for o in labels.objects])
    assert result.heatmap.shape == (scene.camera.height, scene.camera.width)
    assert np.isfinite(result.heatmap).all()
    assert 0.0 <= result.heatmap.min() and result.heatmap.max() <= 1.0
    assert result.heatmap.max() > 0.5  # something explains the decision
    assert result.relation in (1, 2, 3) and 0.0 <= result.probability <= 1.0
    x1, y1, x2, y2 = result.union_box
    assert (x1, y1) == tuple(np.minimum(boxes[0, :2], boxes[1, :2]).astype(int))
    # the relation explained is the one the pipeline predicts for the pair
    pred = pipeline.predict(scene, labels)
    assert result.relation == int(pred.pair_labels[0, 1])
    crop, heat = union_views(scene.rgb(), result)
    assert crop.shape == heat.shape == (224, 224, 3)


def test_pair_heatmap_refusals(box_scene):
    scene, labels = box_scene
    boxes = np.array([o.bbox for o in labels.objects], float)
    with pytest.raises(ValueError, match="learned relation head"):
        pair_gradcam(Pipeline(detector=None, relations="geometric"), scene, boxes, 0, 1)
    with pytest.raises(ValueError, match="two different objects"):
        pair_gradcam(Pipeline(detector=None, relations="vmrn"), scene, boxes, 1, 1)


def test_square_crop_stays_inside_the_image():
    assert square_crop((10, 20, 50, 40), (480, 640)) == (10, 10, 50, 50)
    assert square_crop((600, 400, 640, 480), (480, 640)) == (560, 400, 640, 480)
