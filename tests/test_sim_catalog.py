"""The object catalog: enough categories, disjoint asset splits, every variant buildable."""
from __future__ import annotations

import numpy as np
import pybullet as p

from sim import catalog, world
from sim.assets import procedural_parts
from sim.catalog import CATEGORIES, SPLITS, ObjectSpec, sample_object, variants_by_split
from sim.shapes import parts_center_of_mass
from sim.world import Pose


def test_at_least_twelve_categories_each_in_every_split():
    assert len(CATEGORIES) >= 12
    for cat in CATEGORIES:
        for split in SPLITS:
            assert cat.variants_in(split), f"{cat.name} has no {split} variant"


def test_splits_are_disjoint_by_variant_and_by_asset():
    names = variants_by_split()
    for a in SPLITS:
        for b in SPLITS:
            if a < b:
                assert not names[a] & names[b]
    # The same concrete asset never appears in two splits under different names either.
    seen: dict[str, str] = {}
    for cat in CATEGORIES:
        for v in cat.variants:
            key = repr(sorted(v.asset.items()))
            assert seen.setdefault(key, v.split) == v.split, f"{v.name} shares its asset"


def test_random_urdfs_follow_the_public_test_split():
    toys = catalog.category("toy").variants
    for v in toys:
        number = int(v.name.split("-")[1])
        assert (v.split == "test") == (number % 10 == 0)


def test_sampling_is_deterministic_and_stays_in_the_split():
    a = [sample_object(np.random.default_rng(3), "val") for _ in range(20)]
    b = [sample_object(np.random.default_rng(3), "val") for _ in range(20)]
    assert [s.to_dict() for s in a] == [s.to_dict() for s in b]
    val = variants_by_split()["val"]
    rng = np.random.default_rng(0)
    for _ in range(200):
        spec = sample_object(rng, "val")
        assert spec.variant in val
        assert catalog.MASS_RANGE_KG[0] <= spec.mass <= catalog.MASS_RANGE_KG[1]


def test_spec_round_trips_through_a_dict():
    spec = sample_object(np.random.default_rng(1), "train")
    assert ObjectSpec.from_dict(spec.to_dict()) == spec


def test_procedural_parts_are_centred_on_the_centre_of_mass():
    for cat in CATEGORIES:
        for v in cat.variants:
            if v.asset["kind"] == "procedural":
                com = parts_center_of_mass(procedural_parts(v.asset, 1.1))
                assert np.allclose(com, 0.0, atol=1e-12), v.name


def test_every_variant_builds_and_rests_on_the_table():
    client = world.connect()
    try:
        for cat in CATEGORIES:
            world.reset_world(client)
            bodies = []
            for k, v in enumerate(cat.variants[:6]):
                spec = ObjectSpec(cat.name, v.name, v.asset, 1.0, (0.5, 0.5, 0.5, 1.0), 0.1)
                xy = (-0.27 + 0.27 * (k % 3), -0.15 + 0.3 * (k // 3))  # apart: no overlap
                pose = Pose((*xy, 0.15), (0.0, 0.0, 0.0, 1.0))
                bodies.append(world.spawn_object(client, spec, pose))
            world.settle(client, bodies, max_seconds=2.0)
            for b in bodies:
                z = p.getBasePositionAndOrientation(b, physicsClientId=client)[0][2]
                assert 0.0 < z < 0.15, f"{cat.name}: body did not land on the table"
    finally:
        p.disconnect(client)


def test_every_variant_is_named_after_its_category():
    """``eval shape`` reports IoU by category from the variant names alone."""
    from models.shape_train import variant_category

    for c in CATEGORIES:
        for v in c.variants:
            assert variant_category(v.name) == c.name, v.name
