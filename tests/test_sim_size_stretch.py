"""Shape variety beyond the catalog's variants (`stacklens generate --size-stretch S`): each size
of an object is stretched by its own factor, the rest of the draw is unchanged, and the scene
records the option and the stretched asset it was built from."""
from __future__ import annotations

import json

import numpy as np
import pybullet as p
import pytest

from sim.assets import asset_volume
from sim.catalog import BY_NAME, UNSTRETCHED_PARAMS, sample_object, stretched_asset
from sim.scene_options import SceneOptions

S = 0.2


def test_procedural_sizes_are_stretched_each_on_its_own_and_walls_are_kept():
    bowl = BY_NAME["bowl"].variants_in("train")[0].asset
    before = json.dumps(bowl, sort_keys=True)
    out = stretched_asset(bowl, np.random.default_rng(0), S)
    assert json.dumps(bowl, sort_keys=True) == before  # the catalog's variant is not touched
    for key, value in bowl["params"].items():
        if key in UNSTRETCHED_PARAMS:
            assert out["params"][key] == value
        else:
            assert (1 - S) * value - 1e-5 <= out["params"][key] <= (1 + S) * value + 1e-5
    box = BY_NAME["box"].variants_in("train")[0].asset
    factors = [stretched_asset(box, np.random.default_rng(k), S)["params"][a] / box["params"][a]
               for k in range(5) for a in "xyz"]
    assert len({round(f, 3) for f in factors}) > 10  # independent factors, not one scale


def test_mesh_axes_are_stretched():
    duck = BY_NAME["duck"].variants_in("train")[0].asset
    out = stretched_asset(duck, np.random.default_rng(1), S)
    ratios = np.asarray(out["mesh_scale"]) / np.asarray(duck["mesh_scale"])
    assert np.all((ratios >= 1 - S - 1e-4) & (ratios <= 1 + S + 1e-4))
    assert not np.allclose(ratios, ratios[0])
    assert out["visual"] == duck["visual"] and out["rpy"] == duck["rpy"]


def test_a_stretched_draw_keeps_the_rest_of_the_draw_and_recomputes_the_mass():
    plain = sample_object(np.random.default_rng(5), "train")
    stretched = sample_object(np.random.default_rng(5), "train", stretch=S)
    for field in ("category", "variant", "scale", "color_rgba", "rest_pose", "friction"):
        assert getattr(stretched, field) == getattr(plain, field)
    assert stretched.asset != plain.asset
    density = BY_NAME[stretched.category].density
    expected = np.clip(density * asset_volume(stretched.asset, stretched.scale), 0.02, 1.0)
    assert stretched.mass == pytest.approx(expected, abs=1e-4)


def test_options_are_checked_and_only_those_set_are_recorded():
    assert SceneOptions().generator_fields() == {}
    assert SceneOptions(size_stretch=S).generator_fields() == {"size_stretch": S}
    with pytest.raises(ValueError, match="size_stretch"):
        SceneOptions(size_stretch=0.8)
    with pytest.raises(ValueError, match="size_stretch"):
        SceneOptions(size_stretch=-0.1)


def test_generate_cli_builds_and_records_stretched_scenes(tmp_path, capsys):
    from annotator import load_scene
    from app.cli import main
    from sim.catalog import category

    out = tmp_path / "stretched"
    assert main(["generate", "--out", str(out), "--n", "2", "--seed", "3", "--objects", "2", "3",
                 "--split", "val", "--size-stretch", str(S)]) == 0
    folders = sorted(out.iterdir())
    assert len(folders) == 2
    changed = 0
    for folder in folders:
        scene = json.loads((folder / "scene.json").read_text())
        assert scene["generator"]["size_stretch"] == S
        load_scene(folder)  # a valid scene of the native format
        for obj in scene["objects"]:
            variant = next(v for v in category(obj["category"]).variants
                           if v.name == obj["variant"])
            changed += obj["asset"] != variant.asset
    assert changed > 0
    assert_rebuilds_exactly(folders[0])
    assert main(["generate", "--out", str(tmp_path / "bad"), "--n", "1",
                 "--size-stretch", "0.9"]) == 2
    assert "--size-stretch" in capsys.readouterr().err


def assert_rebuilds_exactly(folder) -> None:
    """The stretched asset in scene.json is enough to rebuild the scene pixel for pixel."""
    from annotator import load_scene
    from sim import rebuild_world, world
    from sim.rebuild import scene_lighting, scene_view
    from sim.render import render

    scene = load_scene(folder)
    client = world.connect()
    try:
        bodies = rebuild_world(client, scene)
        frame = render(client, scene_view(scene), scene_lighting(scene),
                       {b: i for i, b in bodies.items()})
        assert np.array_equal(frame.instances, scene.instances())
        assert np.array_equal(frame.depth_mm, scene.depth_mm())
    finally:
        p.disconnect(client)
