"""Fitted boosted trees as plain arrays: a forest that loads with ``torch.load(weights_only=True)``
and predicts in numpy, all trees at once, without scikit-learn or pickle.

scikit-learn's histogram gradient boosting fits the trees at training time only;
``forest_from_sklearn`` flattens them. The relation trees (``models.relations.trees``) and the
join gate of the depth segments (``models.join_gate``) are such forests.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass
class FlatForest:
    """Node k of the forest splits on ``feature[k]`` at ``threshold[k]`` (go left when
    ``x <= threshold``, or when x is NaN and ``missing_left[k]``) or, when ``leaf[k]``, adds
    ``value[k]`` to the raw score of output ``tree_class`` of its tree. Raw scores = baseline +
    sums (one output for a binary classifier, one per class otherwise)."""

    feature: np.ndarray  # (nodes,) int64
    threshold: np.ndarray  # (nodes,) float64
    left: np.ndarray  # (nodes,) int64, absolute node index
    right: np.ndarray  # (nodes,) int64
    missing_left: np.ndarray  # (nodes,) bool
    leaf: np.ndarray  # (nodes,) bool
    value: np.ndarray  # (nodes,) float64
    roots: np.ndarray  # (trees,) int64
    tree_class: np.ndarray  # (trees,) int64, the output each tree adds to
    baseline: np.ndarray  # (outputs,) float64
    depth: int  # the deepest path, in splits

    _INTEGER_FIELDS = ("feature", "left", "right", "roots", "tree_class")
    _BOOL_FIELDS = ("missing_left", "leaf")

    def __post_init__(self) -> None:
        n_nodes = len(self.feature)
        for name in ("threshold", "left", "right", "missing_left", "leaf", "value"):
            if len(getattr(self, name)) != n_nodes:
                raise ValueError(f"trees: {name} has {len(getattr(self, name))} entries, "
                                 f"expected one per node ({n_nodes})")
        if len(self.roots) != len(self.tree_class):
            raise ValueError("trees: roots and tree_class differ in length")
        inner = ~self.leaf
        if n_nodes and (np.any(self.roots >= n_nodes) or np.any(self.left[inner] >= n_nodes)
                        or np.any(self.right[inner] >= n_nodes)):
            raise ValueError("trees: a node index points outside the forest")
        if len(self.tree_class) and (self.tree_class.min() < 0
                                     or self.tree_class.max() >= len(self.baseline)):
            raise ValueError("trees: a tree adds to an output without a baseline score")

    @cached_property
    def values_read(self) -> int:
        """How many values of a row the splits read (1 + the highest feature they split on)."""
        inner = ~self.leaf
        return int(self.feature[inner].max()) + 1 if inner.any() else 0

    def raw_scores(self, rows: np.ndarray) -> np.ndarray:
        """(k, outputs) raw scores. Every (row, tree) walk advances one level per step, and
        only the walks that have not reached a leaf are carried to the next step."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] < self.values_read:
            raise ValueError(f"trees: rows of {rows.shape[-1] if rows.ndim else 0} values, "
                             f"the trees read {self.values_read}")
        k, n_trees = len(rows), len(self.roots)
        feature, threshold, left, right, leaf = (  # locals: the loop below is the hot path
            self.feature, self.threshold, self.left, self.right, self.leaf)
        node = np.tile(self.roots, k)  # walk w: row w // n_trees, tree w % n_trees
        start = (np.arange(k) * rows.shape[1]).repeat(n_trees)
        flat = rows.reshape(-1)
        has_nan = bool(np.isnan(flat).any())
        walking = np.flatnonzero(~leaf[node])
        while len(walking):
            at = node[walking]
            x = flat[start[walking] + feature[at]]
            go_left = x <= threshold[at]
            if has_nan:
                go_left = np.where(np.isnan(x), self.missing_left[at], go_left)
            at = np.where(go_left, left[at], right[at])
            node[walking] = at
            walking = walking[~leaf[at]]
        values = self.value[node].reshape(k, n_trees)
        scores = np.tile(self.baseline, (k, 1))
        for c in range(len(self.baseline)):
            scores[:, c] += values[:, self.tree_class == c].sum(axis=1)
        return scores

    def to_arrays(self) -> dict[str, np.ndarray | int]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    @classmethod
    def from_arrays(cls, arrays: dict):
        missing = [name for name in cls.__dataclass_fields__ if name not in arrays]
        if missing:
            raise ValueError(f"trees: missing {', '.join(missing)}")

        def kind(name: str):
            return (np.int64 if name in cls._INTEGER_FIELDS else
                    bool if name in cls._BOOL_FIELDS else np.float64)

        values = {name: np.asarray(arrays[name], dtype=kind(name))
                  for name in cls.__dataclass_fields__ if name != "depth"}
        return cls(**values, depth=int(arrays["depth"]))


def forest_arrays_from_sklearn(model) -> dict[str, np.ndarray | int]:
    """The arrays of a fitted ``HistGradientBoostingClassifier`` (numerical features only):
    ``FlatForest`` fields."""
    parts, roots, tree_class, offset, depth = [], [], [], 0, 0
    for iteration in model._predictors:
        for c, predictor in enumerate(iteration):
            nodes = predictor.nodes
            if np.any(nodes["is_categorical"]):
                raise ValueError("trees: categorical splits are not supported")
            parts.append((nodes, offset))
            roots.append(offset)
            tree_class.append(c)
            offset += len(nodes)
            depth = max(depth, int(predictor.get_max_depth()))

    def cat(field: str, shift: bool = False) -> np.ndarray:
        return np.concatenate([n[field].astype(np.int64) + o if shift else n[field]
                               for n, o in parts])

    return dict(feature=cat("feature_idx").astype(np.int64),
                threshold=cat("num_threshold").astype(np.float64),
                left=cat("left", shift=True), right=cat("right", shift=True),
                missing_left=cat("missing_go_to_left").astype(bool),
                leaf=cat("is_leaf").astype(bool), value=cat("value").astype(np.float64),
                roots=np.asarray(roots, np.int64), tree_class=np.asarray(tree_class, np.int64),
                baseline=np.asarray(model._baseline_prediction, dtype=np.float64).reshape(-1),
                depth=depth)


def forest_from_sklearn(model) -> FlatForest:
    return FlatForest(**forest_arrays_from_sklearn(model))
