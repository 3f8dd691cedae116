"""3D pair descriptors from the depth image, and relation heads that use them."""
import numpy as np
import pytest
import torch

from annotator import Store
from models.depth_geometry import DEPTH_GEOMETRY_DIM, depth_geometry_table
from models.op2l import GEOMETRY_DIM, ObjectPairPooling
from models.relations import ARCHS, RelationConfig, RelationNet
from scene_factory import make_box_scene

# column names of the descriptor, in order (see models/depth_geometry.py)
(S_LOW, S_MID, S_HIGH, O_LOW, O_MID, O_HIGH, GAP, CLOSEST, S_SHARED, O_SHARED, HIGHER, DIFF, DIST,
 CONTACT_DZ, LOW_CLOSEST, FROM_MASKS) = range(16)


@pytest.fixture
def tower_table(tmp_path):
    # box 1 (z 0–5 cm) carries box 2 (z 5–10 cm); block 3 stands 6 cm beside box 1
    store = Store(make_box_scene(tmp_path, 3).parent)
    scene, labels = store.load("box-scene")
    boxes = np.array([o.bbox for o in labels.objects], dtype=float)
    assert labels.object_ids == [1, 2, 3]
    return depth_geometry_table(scene, boxes, [o.instance for o in labels.objects])


def test_descriptor_of_a_box_resting_on_another(tower_table):
    t = tower_table
    assert t.shape == (3, 3, DEPTH_GEOMETRY_DIM) and t.dtype == np.float32
    assert np.all(t[np.arange(3), np.arange(3)] == 0)
    top_on_bottom = t[1, 0]
    assert top_on_bottom[S_LOW] == pytest.approx(0.5, abs=0.08)  # 5 cm, in decimetres
    assert top_on_bottom[S_HIGH] == pytest.approx(1.0, abs=0.05)
    assert top_on_bottom[GAP] == pytest.approx(0.0, abs=0.08)  # bottom of 2 meets top of 1
    assert top_on_bottom[CLOSEST] < 0.1  # within 1 cm (points are ~6 mm apart at stride 4)
    # 2 hides the top of 1: the footprints share only 1's visible rim, where 2 is higher
    assert top_on_bottom[S_SHARED] > 0
    assert top_on_bottom[HIGHER] > 0.9 and top_on_bottom[DIFF] > 0.2
    assert top_on_bottom[LOW_CLOSEST] < 0.1  # 2's underside touches 1
    assert top_on_bottom[CONTACT_DZ] >= 0  # and where they touch 2 is the upper one
    bottom_under_top = t[0, 1]
    assert bottom_under_top[CONTACT_DZ] <= 0
    assert bottom_under_top[GAP] == pytest.approx(-1.0, abs=0.1)
    assert bottom_under_top[HIGHER] < 0.1
    # the converse reads the same numbers from the other side
    assert bottom_under_top[S_LOW] == top_on_bottom[O_LOW]
    assert bottom_under_top[DIST] == top_on_bottom[DIST]


def test_descriptor_of_objects_side_by_side(tower_table):
    beside = tower_table[2, 0]
    assert beside[S_SHARED] == 0 and beside[O_SHARED] == 0 and beside[HIGHER] == 0
    assert beside[CLOSEST] == pytest.approx(0.6, abs=0.1)  # 6 cm gap
    assert beside[S_LOW] < 0.1  # stands on the table
    assert beside[LOW_CLOSEST] > 0.5


def test_detected_boxes_use_box_pixels(tmp_path):
    # without instance ids the upper box also owns what is visible behind and below it
    store = Store(make_box_scene(tmp_path, 3).parent)
    scene, labels = store.load("box-scene")
    boxes = np.array([o.bbox for o in labels.objects], dtype=float)
    masks = depth_geometry_table(scene, boxes, [o.instance for o in labels.objects])
    pixels = depth_geometry_table(scene, boxes)
    assert pixels[1, 0, S_LOW] < masks[1, 0, S_LOW] - 0.1
    assert pixels[1, 0, HIGHER] > 0.5 and pixels[1, 0, S_HIGH] == pytest.approx(1.0, abs=0.05)
    assert masks[1, 0, FROM_MASKS] == 1 and pixels[1, 0, FROM_MASKS] == 0


def test_box_without_depth_points_gets_far_descriptor(tmp_path):
    store = Store(make_box_scene(tmp_path, 3).parent)
    scene, labels = store.load("box-scene")
    boxes = np.array([o.bbox for o in labels.objects] + [[0, 0, 2, 2]], dtype=float)  # an empty corner
    t = depth_geometry_table(scene, boxes)
    assert np.all(np.isfinite(t))
    assert t[3, 0, CLOSEST] == 1.0 and t[3, 0, S_SHARED] == 0


@pytest.mark.parametrize("arch", ARCHS)
def test_heads_with_depth_geometry_take_tables(arch, tower_table):
    g = torch.Generator().manual_seed(0)
    feats = {k: torch.randn(1, 128, h, w, generator=g)
             for k, (h, w) in {"0": (60, 80), "1": (30, 40), "2": (15, 20)}.items()}
    boxes = [torch.tensor([[200., 150, 400, 300], [250, 100, 350, 180], [420, 200, 480, 260]])]
    net = RelationNet(RelationConfig(arch=arch, depth_geometry=True)).eval()
    with pytest.raises(ValueError, match="depth geometry"):
        net(feats, boxes, [(480, 640)])
    out = net(feats, boxes, [(480, 640)], [torch.from_numpy(tower_table)])[0]
    assert out.logits.shape == (6, 3)
    pooled = ObjectPairPooling(["0", "1", "2"])(feats, boxes, [(480, 640)])[0]
    extended = pooled.with_pair_table(torch.from_numpy(tower_table))
    assert extended.geometry.shape == (6, GEOMETRY_DIM + DEPTH_GEOMETRY_DIM)
    assert torch.equal(extended.geometry[2, GEOMETRY_DIM:], torch.from_numpy(tower_table[1, 0]))
