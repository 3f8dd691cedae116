"""A relation head of gradient-boosted trees on the 3D pair descriptors and the boxes' layout.

Support is geometry: does the subject touch the other object with its underside, is it higher
where their footprints overlap. The descriptors of ``models.depth_geometry`` say exactly that,
and trees fitted on them (scikit-learn's histogram gradient boosting, at training time only)
need no image features at all. The fitted trees are kept as plain arrays (``TreeEnsemble``, a
``models.flat_forest.FlatForest``) so that a checkpoint loads with
``torch.load(weights_only=True)`` and predicts in numpy, without scikit-learn or pickle.

A pair's row: the descriptor of (s, o), that of (o, s), and the boxes' layout (log width and
height ratios, centre offsets and bottom / top edge offsets over the image size, IoU, the
intersection over each box's area, the number of objects), and each object's context among the
others: how close its underside comes to a third object, and how many objects its underside
touches (does something else hold it up?). Trees fitted with a category vocabulary also read
each object's category, one-hot (a tray holds things up, a ball rarely does): the labelled
category for ground-truth boxes, the classifier's for detected objects.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotator import CHILD, FATHER, NOREL

from ..depth_geometry import CLOSEST, DEPTH_GEOMETRY_DIM
from ..flat_forest import FlatForest, forest_arrays_from_sklearn
from ..metrics import iou
from ..relation_tree import combine_converse, no_relation_probabilities

LAYOUT_DIM = 10
CONTEXT_DIM = 4
ROW_DIM = 2 * DEPTH_GEOMETRY_DIM + LAYOUT_DIM + CONTEXT_DIM  # without the categories
_UNDERSIDE = 14  # descriptor column: closest distance from s's lowest quarter to o (dm)
_TOUCH_DM = 0.05  # an underside this close (5 mm) to an object touches it
# column of the probability table ([FATHER, CHILD, NOREL], as the other heads) of each label
_COLUMN = {FATHER: 0, CHILD: 1, NOREL: 2}
_FATHER_COL, _CHILD_COL = _COLUMN[FATHER], _COLUMN[CHILD]  # (s, o, FATHER): o rests on s
SCENE_CONTEXT_DIM = 9  # the second pass's extra columns (scene_context)
SECOND_PREFIX = "second."  # the second pass's arrays in a checkpoint's state


def box_layout(boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(n, n, LAYOUT_DIM) layout of every ordered pair of exclusive-coordinate boxes;
    ``image_size`` is (height, width)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    height, width = image_size
    n = len(b)
    w = np.maximum(b[:, 2] - b[:, 0], 1.0)
    h = np.maximum(b[:, 3] - b[:, 1], 1.0)
    cx, cy = (b[:, 0] + b[:, 2]) / 2 / width, (b[:, 1] + b[:, 3]) / 2 / height
    ix = np.clip(np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1], b[None, :, 1]), 0, None)
    inter, area = ix * iy, w * h
    return np.stack([np.log(w[:, None] / w[None]), np.log(h[:, None] / h[None]),
                     cx[:, None] - cx[None], cy[:, None] - cy[None],
                     (b[:, None, 3] - b[None, :, 3]) / height, (b[:, None, 1] - b[None, :, 1]) / height,
                     iou(b, b), inter / area[:, None], inter / area[None], np.full((n, n), float(n))],
                    axis=-1)


def object_context(descriptors: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(k, CONTEXT_DIM) per pair (s, o): the closest approach of s's underside to an object
    other than o and of o's underside to an object other than s (dm, at most 1.0 = far), and
    how many objects the underside of s and of o touches (within 5 mm)."""
    n = len(descriptors)
    under = descriptors[..., _UNDERSIDE].astype(np.float64)
    under = np.where(np.eye(n, dtype=bool), np.inf, under)
    s, o = pairs[:, 0], pairs[:, 1]
    k = np.arange(len(pairs))

    def closest_other(subject: np.ndarray, partner: np.ndarray) -> np.ndarray:
        u = under[subject].copy()
        u[k, partner] = np.inf
        return np.minimum(u.min(axis=1), 1.0) if n > 2 else np.ones(len(pairs))

    touches = (under < _TOUCH_DM).sum(axis=1)
    return np.stack([closest_other(s, o), closest_other(o, s), touches[s], touches[o]], axis=1)


def row_width(vocabulary: tuple[str, ...] | list[str] = ()) -> int:
    """Values per row: the geometry, then one-hot categories of s and of o."""
    return ROW_DIM + 2 * len(vocabulary)


def category_onehot(categories: list[str], vocabulary: tuple[str, ...] | list[str]) -> np.ndarray:
    """(n, len(vocabulary)) one-hot rows; a category outside the vocabulary is all zeros."""
    index = {name: k for k, name in enumerate(vocabulary)}
    out = np.zeros((len(categories), len(vocabulary)))
    for row, name in enumerate(categories):
        if name in index:
            out[row, index[name]] = 1.0
    return out


def category_columns(pair_categories: np.ndarray, vocabulary: tuple[str, ...] | list[str]
                     ) -> np.ndarray:
    """(k, 2 len(vocabulary)): the one-hot categories of s, then of o, of k pairs' (k, 2)
    category names — the last columns of a row."""
    names = np.asarray(pair_categories, dtype=object).reshape(-1, 2)
    return np.concatenate([category_onehot(list(names[:, 0]), vocabulary),
                           category_onehot(list(names[:, 1]), vocabulary)], axis=1)


def pair_rows(descriptors: np.ndarray, boxes: np.ndarray, image_size: tuple[int, int],
              pairs: np.ndarray | None = None, categories: list[str] | None = None,
              vocabulary: tuple[str, ...] | list[str] = ()) -> tuple[np.ndarray, np.ndarray]:
    """The trees' input rows (k, row_width(vocabulary)) of ``pairs`` (k, 2; default every
    ordered pair) from the (n, n, DEPTH_GEOMETRY_DIM) descriptor table, and the pairs; with a
    ``vocabulary``, the objects' ``categories`` (None: unknown, all zeros) end each row."""
    n = len(descriptors)
    if pairs is None:
        ii, jj = np.nonzero(~np.eye(n, dtype=bool))
        pairs = np.stack([ii, jj], axis=1)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    s, o = pairs[:, 0], pairs[:, 1]
    layout = box_layout(boxes, image_size)
    parts = [descriptors[s, o], descriptors[o, s], layout[s, o], object_context(descriptors, pairs)]
    if len(vocabulary):
        names = np.asarray(list(categories) if categories is not None else [""] * n, dtype=object)
        parts.append(category_columns(names[pairs], vocabulary))
    rows = np.concatenate(parts, axis=1)
    return rows.astype(np.float64), pairs


@dataclass
class TreeEnsemble(FlatForest):
    """Fitted multiclass boosted trees (``models.flat_forest.FlatForest``) whose classes are
    pair labels: softmax of the raw scores = the class probabilities."""

    labels: np.ndarray  # (classes,) int64 pair labels (FATHER / CHILD / NOREL) of the classes

    _INTEGER_FIELDS = FlatForest._INTEGER_FIELDS + ("labels",)

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.baseline) != len(self.labels):
            raise ValueError("trees: one baseline score per class expected")
        if not set(int(v) for v in self.labels) <= set(_COLUMN):
            raise ValueError(f"trees: class labels must be pair labels {sorted(_COLUMN)}")

    def pair_probabilities(self, rows: np.ndarray) -> np.ndarray:
        """(k, 3) probabilities over [FATHER, CHILD, NOREL], the other heads' column order."""
        scores = self.raw_scores(rows)
        scores -= scores.max(axis=1, keepdims=True)
        p = np.exp(scores)
        p /= p.sum(axis=1, keepdims=True)
        out = np.zeros((len(rows), 3))
        for c, label in enumerate(self.labels):
            out[:, _COLUMN[int(label)]] = p[:, c]
        return out


def from_sklearn(model) -> TreeEnsemble:
    """Flatten a fitted ``HistGradientBoostingClassifier`` of pair labels."""
    arrays = forest_arrays_from_sklearn(model)
    labels = np.asarray(model.classes_, dtype=np.int64)
    if len(labels) == 2 or len(arrays["baseline"]) != len(labels):
        raise ValueError("trees: a classifier of at least three pair labels is expected")
    return TreeEnsemble(**arrays, labels=labels)


def near_pairs(descriptors: np.ndarray, near_dm: float | None) -> np.ndarray:
    """(k, 2) ordered pairs to score: those closer than ``near_dm`` decimetres in either
    direction (nothing rests on an object it does not touch; the other heads' near filter)."""
    n = len(descriptors)
    keep = ~np.eye(n, dtype=bool)
    if near_dm is not None:
        closest = descriptors[..., CLOSEST]
        keep &= np.minimum(closest, closest.T) < near_dm
    ii, jj = np.nonzero(keep)
    return np.stack([ii, jj], axis=1)


def scene_table(n: int, pairs: np.ndarray, pair_probs: np.ndarray) -> np.ndarray:
    """(n, n, 3) probabilities of a scene whose scored ``pairs`` (k, 2) got ``pair_probs``
    (k, 3); every other pair is no relation."""
    probs = no_relation_probabilities(n)
    if len(pairs):
        probs[pairs[:, 0], pairs[:, 1]] = pair_probs
    return probs


def scene_context(probs: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(k, SCENE_CONTEXT_DIM) what a first pass says about the rest of the scene, per pair
    (s, o) of ``pairs``, from its (n, n, 3) probabilities averaged with their converses: its
    answer for (s, o); and for s, then o, the strongest and the summed chance of resting on an
    object other than the pair's, and the strongest chance of holding one up.

    Whether s has another support decides between "both hold it" and "a neighbour it only
    touches"; one object's rows alone cannot see that."""
    p = combine_converse(probs)
    n = len(p)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    s, o = pairs[:, 0], pairs[:, 1]
    others = ~np.eye(n, dtype=bool)[s] & ~np.eye(n, dtype=bool)[o]  # (k, n): neither s nor o

    def side(x: np.ndarray) -> list[np.ndarray]:
        rests = np.where(others, p[x, :, _CHILD_COL], 0.0)  # x rests on a third object
        holds = np.where(others, p[x, :, _FATHER_COL], 0.0)  # a third object rests on x
        return [rests.max(axis=1, initial=0.0), rests.sum(axis=1), holds.max(axis=1, initial=0.0)]

    return np.column_stack([p[s, o], *side(s), *side(o)]) if len(pairs) else \
        np.zeros((0, SCENE_CONTEXT_DIM))


@dataclass
class TreeRelations:
    """The trees as a relation stage: descriptor table, boxes (and categories, when the trees
    read them) in, (n, n, 3) pair probabilities out; pairs the near filter drops are no
    relation. With ``second``, a second pass of trees reads each row again with the first
    pass's view of the scene (:func:`scene_context`) and gives the answer."""

    trees: TreeEnsemble
    near_dm: float | None
    vocabulary: tuple[str, ...] = ()  # the categories the trees read; () = none
    second: TreeEnsemble | None = None

    def scene_probabilities(self, descriptors: np.ndarray, boxes: np.ndarray,
                            image_size: tuple[int, int], categories: list[str] | None = None
                            ) -> np.ndarray:
        n = len(descriptors)
        rows, pairs = pair_rows(descriptors, boxes, image_size,
                                near_pairs(descriptors, self.near_dm), categories, self.vocabulary)
        if not len(rows):
            return no_relation_probabilities(n)
        first = self.trees.pair_probabilities(rows)
        if self.second is None:
            return scene_table(n, pairs, first)
        context = scene_context(scene_table(n, pairs, first), pairs)
        return scene_table(n, pairs, self.second.pair_probabilities(
            np.concatenate([rows, context], axis=1)))
