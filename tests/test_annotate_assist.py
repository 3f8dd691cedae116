"""Suggestions for the labeller from the baseline or a bundled relation model."""
from __future__ import annotations

import pytest

import sample_scenes
from annotator import Labels, Store
from app.annotate_assist import suggest_relations


@pytest.mark.parametrize("relations", ["geometric", "trees", "gsaged"])
def test_suggestions_relate_the_labelled_objects_as_the_pipeline_does(relations):
    from models.pipeline import Pipeline

    store = Store(sample_scenes.path())
    scene, labels = store.load("test-s3-00000")
    suggested = suggest_relations(scene, labels, relations)
    ids = set(labels.object_ids)
    assert suggested and all(r.child in ids and r.parent in ids for r in suggested)
    expected = Pipeline(detector=None, relations=relations).predict(scene, labels)
    assert set(suggested) == set(expected.graph.relations)


def test_suggestions_need_objects():
    store = Store(sample_scenes.path())
    scene, _ = store.load("test-s3-00000")
    with pytest.raises(ValueError, match="add objects first"):
        suggest_relations(scene, Labels(), "gsaged")
