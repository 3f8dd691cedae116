"""Help for the labeller that needs the models or the simulator (the app joins them; annotator
never imports either): relations suggested by the geometric baseline or a relation model, and
the removal test on the rebuilt world of a synthetic scene."""
from __future__ import annotations

import threading

from annotator import Labels, Relation, Scene

_pipelines: dict[str, object] = {}  # relation head name → Pipeline on the labelled boxes
_pipeline_lock = threading.Lock()


def suggest_relations(scene: Scene, labels: Labels, relations: str = "geometric"
                      ) -> list[Relation]:
    """Relations among the labelled boxes (acyclic) from the geometric RGB-D baseline or a
    bundled relation model ("trees", "gsaged", "gvmrn", "vmrn"), fed the labelled boxes and
    masks."""
    if not labels.objects:
        raise ValueError("add objects first: suggestions relate the labelled objects")
    if scene.image_path("depth") is None or not scene.image_path("depth").exists():
        raise ValueError("suggestions need a depth image (the baseline and the models' 3D "
                         "descriptors use it); this scene has none")
    with _pipeline_lock:
        if relations not in _pipelines:
            from models.pipeline import Pipeline

            _pipelines[relations] = Pipeline(detector=None, relations=relations)
        pipeline = _pipelines[relations]
    prediction = pipeline.predict(scene, labels)
    return list(prediction.graph.relations)


def physics_relations(scene: Scene, labels: Labels) -> list[Relation]:
    """Support relations found by the removal test in the scene's rebuilt PyBullet world,
    as object ids of ``labels`` (objects matched through their instance ids)."""
    if scene.source != "synthetic" or not scene.objects or any("pose" not in o
                                                               for o in scene.objects):
        raise ValueError("only generated scenes can be rebuilt in the simulator (this one has "
                         "no recorded object poses)")
    import pybullet as p

    from sim.physics_labels import support_relations
    from sim.rebuild import rebuild_world
    from sim.world import connect

    client = connect()
    try:
        bodies = rebuild_world(client, scene)  # instance → body
        edges = support_relations(client, list(bodies.values()))
    finally:
        p.disconnect(client)
    instance_of = {body: inst for inst, body in bodies.items()}
    object_of = {o.instance: o.id for o in labels.objects if o.instance is not None}
    out = []
    for child, parent in edges:
        c, q = object_of.get(instance_of[child]), object_of.get(instance_of[parent])
        if c is not None and q is not None:
            out.append(Relation(c, q))
    return out
