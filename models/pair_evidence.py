"""What the relation trees read for one pair: the 3D descriptor values behind their decision,
in centimetres and shares, as the failure inspector shows them (the trees look at no pixels,
so there is no Grad-CAM of them; these numbers are their whole input besides the boxes and,
for trees that read them, the two objects' categories)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotator import CHILD, FATHER, NOREL, Scene

from .depth_geometry import CLOSEST, depth_geometry_table
from .gradcam import union_of
from .pipeline import Prediction

_CM = 10.0  # descriptor decimetres → centimetres


@dataclass(frozen=True)
class PairEvidence:
    union_box: tuple[int, int, int, int]  # exclusive pixel box around both objects
    relation: int  # FATHER, CHILD or NOREL of i with respect to j, the most likely
    probability: float  # its converse-combined probability
    lines: tuple[str, ...]  # one reading per line, subject first


def relation_phrase(relation: int, a: str, b: str) -> str:
    """A pair label of ``a`` with respect to ``b`` in words."""
    return {FATHER: f"{b} rests on {a}", CHILD: f"{a} rests on {b}",
            NOREL: f"no relation between {a} and {b}"}[relation]


def _higher(dm: float) -> str:
    """A signed height difference (dm) in words: "0.4 cm higher" / "0.4 cm lower"."""
    cm = float(dm) * _CM
    return f"{abs(cm):.1f} cm {'higher' if cm >= 0 else 'lower'}"


def _above(dm: float) -> str:
    """A signed offset (dm) from a top in words: "1.0 cm above" / "14.8 cm below"."""
    cm = float(dm) * _CM
    return f"{abs(cm):.1f} cm {'above' if cm >= 0 else 'below'}"


def describe_pair(d: np.ndarray, d_converse: np.ndarray, a: str, b: str) -> tuple[str, ...]:
    """Readings of the descriptor ``d`` of (a, b) and ``d_converse`` of (b, a)."""
    lines = [f"closest points {d[CLOSEST] * _CM:.1f} cm apart"
             + (" (10 cm or more: too far to touch)" if d[CLOSEST] >= 1.0 else "")]
    if d[CLOSEST] < 1.0:
        lines.append(f"{a}'s underside comes within {d[14] * _CM:.1f} cm of {b}, "
                     f"{b}'s within {d_converse[14] * _CM:.1f} cm of {a}")
        lines.append(f"where they come closest {a} is {_higher(d[13])} than {b}")
    lines.append(f"{a}'s lowest point is {_above(d[6])} {b}'s top, "
                 f"{b}'s lowest {_above(d_converse[6])} {a}'s top")
    if d[8] > 0 or d[9] > 0:
        lines.append(f"their footprints overlap: {d[8]:.0%} of {a}'s, {d[9]:.0%} of {b}'s; "
                     f"{a} is higher in {d[10]:.0%} of the shared cells "
                     f"(by {d[11] * _CM:+.1f} cm on average)")
    else:
        lines.append("their footprints on the table do not overlap")
    lines.append("points from " + ("the objects' masks" if d[15] else "the boxes' pixels"))
    return tuple(lines)


def pair_evidence(scene: Scene, prediction: Prediction, i: int, j: int,
                  names: tuple[str, str], gt_instances: list[int | None] | None = None,
                  read_categories: bool = False) -> PairEvidence:
    """The trees' reading of the predicted objects ``i`` and ``j`` (indices into the
    prediction) and their most likely relation. The points come from the labelled masks
    (``gt_instances``: the instance of each labelled box, for a prediction on GT boxes), else
    from the predicted masks, else from the box pixels — as the pipeline took them.
    ``read_categories``: the trees also read the predicted categories (a last line says so)."""
    boxes = prediction.boxes
    n = len(boxes)
    if not (0 <= i < n and 0 <= j < n) or i == j:
        raise ValueError(f"a pair of two different objects among {n}, not ({i}, {j})")
    ids, image = gt_instances, None
    if gt_instances is None and prediction.instance_image is not None:
        ids, image = list(prediction.object_ids), prediction.instance_image
    table = depth_geometry_table(scene, boxes, ids, [(i, j), (j, i)], instance_image=image)
    union = union_of(boxes[i], boxes[j], (scene.camera.height, scene.camera.width))
    probs = prediction.pair_probs[i, j]  # over [FATHER, CHILD, NOREL]
    k = int(np.argmax(probs))
    lines = describe_pair(table[i, j], table[j, i], *names)
    if read_categories:
        lines += (f"categories read: {names[0]} as {prediction.categories[i]}, "
                  f"{names[1]} as {prediction.categories[j]}",)
    return PairEvidence(union, (FATHER, CHILD, NOREL)[k], float(probs[k]), lines)
