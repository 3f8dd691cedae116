"""Training the relation trees (``models.relations.trees``): one input row per ordered pair of
labelled objects (their masks give the points), the labelled pair relation as the target,
scikit-learn's histogram gradient boosting as the fitter. No image features, no GPU: a few
minutes on 1500 scenes on a 2-core CPU, most of it reading the scenes. With
``read_categories`` (the default) the rows also carry each object's category: the labelled
one in the labelled objects' rows, the classifier's in the depth segments' rows (what the
trees get at run time).

    stacklens train relations --arch trees --data data/train data/train_crowded --out trees.pt
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from annotator import NOREL, Store
from annotator.relation_graph import RelationGraph

from .checkpoint import Checkpoint, CheckpointError, save_checkpoint
from .classifier_ensemble import CROP_CLASSIFIERS
from .depth_geometry import depth_geometry_table
from .metrics import match_detections
from .pipeline import classify_segments
from .relations.trees import (ROW_DIM, SCENE_CONTEXT_DIM, SECOND_PREFIX, TreeEnsemble,
                             category_columns, from_sklearn, near_pairs, pair_rows, row_width,
                             scene_context, scene_table)
from .train import TrainReport, as_folders

from .loading import TREES_KIND, load_join_gate_for, load_named_merge_net, load_object_model


@dataclass
class TreeConfig:
    """The boosting settings and the near-pair filter the trees are trained and used with."""

    max_iter: int = 150
    learning_rate: float = 0.1
    max_leaf_nodes: int = 63
    l2_regularization: float = 1.0
    # As RelationConfig.near_dm: pairs whose closest points are this far apart or more
    # (decimetres, in either direction) are no relation, neither fitted nor scored.
    near_dm: float | None = 1.0
    # read each object's category (one-hot over the categories of the training rows)
    read_categories: bool = True
    # a second pass of trees that reads each row with the first pass's view of the scene
    # (models.relations.trees.scene_context), fitted on out-of-fold first-pass answers
    second_pass: bool = False
    # the second pass's boosting rounds (None: max_iter); fewer keep the relation stage fast
    second_max_iter: int | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PairRows:
    """Training rows of the geometry (k, ROW_DIM), their pair labels (k,) and the category
    names of each pair's two objects (k, 2), from which the one-hot columns are made once
    the vocabulary of all the rows is known. Each row also records its pair (k, 2) within
    its object set (``group``: the labelled objects or the segments of one scene; ``size``:
    that set's number of objects) and its ``scene``, so a scene's rows can be put back in a
    table (the second pass reads them so) and kept in one fold."""

    rows: np.ndarray
    targets: np.ndarray
    categories: np.ndarray
    pairs: np.ndarray
    group: np.ndarray
    size: np.ndarray
    scene: np.ndarray

    _FIELDS = ("rows", "targets", "categories", "pairs", "group", "size", "scene")

    @classmethod
    def empty(cls) -> "PairRows":
        return cls(np.zeros((0, ROW_DIM)), np.zeros(0, np.int64), np.zeros((0, 2), dtype=object),
                   np.zeros((0, 2), np.int64), *(np.zeros(0, np.int64) for _ in range(3)))

    @classmethod
    def concat(cls, parts: list["PairRows"]) -> "PairRows":
        """The rows of ``parts`` in order, each part its own group."""
        if not parts:
            return cls.empty()
        out = cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls._FIELDS))
        out.group = np.concatenate([np.full(len(p.rows), k) for k, p in enumerate(parts)]
                                   ).astype(np.int64)
        return out

    def group_context(self, pair_probs: np.ndarray) -> np.ndarray:
        """(k, SCENE_CONTEXT_DIM): each row's scene context from the first-pass answers
        ``pair_probs`` (k, 3) of its group's rows."""
        out = np.zeros((len(self.rows), SCENE_CONTEXT_DIM))
        if not len(self.group):  # np.split of nothing still gives one empty part
            return out
        order = np.argsort(self.group, kind="stable")
        starts = np.flatnonzero(np.r_[True, np.diff(self.group[order]) != 0])
        for rows in np.split(order, starts[1:]):
            table = scene_table(int(self.size[rows[0]]), self.pairs[rows], pair_probs[rows])
            out[rows] = scene_context(table, self.pairs[rows])
        return out


def _labelled_rows(table: np.ndarray, boxes: np.ndarray, R: np.ndarray, image_size,
                   near_dm: float | None, categories: list[str]) -> PairRows:
    rows, pairs = pair_rows(table, boxes, image_size, near_pairs(table, near_dm))
    names = np.asarray(categories, dtype=object)[pairs].reshape(-1, 2)
    k = len(rows)
    return PairRows(rows, R[pairs[:, 0], pairs[:, 1]], names, pairs, np.zeros(k, np.int64),
                    np.full(k, len(boxes), np.int64), np.zeros(k, np.int64))


def scene_rows(store: Store, key: str, near_dm: float | None, segments=None) -> list[PairRows]:
    """The rows of a labelled scene's near ordered pairs: of the labelled objects (their
    masks and categories), and with ``segments`` (a crop classifier and a merge step, as the
    pipeline cuts objects) also of the kept depth segments matched to the labels at IoU > 0.5
    whatever their class, with the segments' masks and predicted categories — what the
    trees get at run time."""
    scene, labels = store.load(key)
    boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
    if len(boxes) < 2:
        return []
    size = (scene.camera.height, scene.camera.width)
    depth = scene.depth_m()
    R = RelationGraph.from_labels(labels).pair_labels()
    table = depth_geometry_table(scene, boxes, [o.instance for o in labels.objects], depth_m=depth)
    parts = [_labelled_rows(table, boxes, R, size, near_dm, [o.category for o in labels.objects])]
    if segments is not None:
        classifier, merge_net, join_gate = segments
        objects = classify_segments(classifier, scene.rgb(), depth, scene, merge_net=merge_net,
                                    join_gate=join_gate)
        match = match_detections(objects.boxes, np.zeros(len(objects.boxes)), boxes,
                                 np.zeros(len(boxes)))
        ok = np.flatnonzero(match >= 0)
        if len(ok) >= 2:
            ids = [objects.instance_ids[k] for k in ok]
            seg_table = depth_geometry_table(scene, objects.boxes[ok], ids, depth_m=depth,
                                             instance_image=objects.instance_image)
            gt = match[ok]
            parts.append(_labelled_rows(seg_table, objects.boxes[ok], R[np.ix_(gt, gt)], size,
                                        near_dm, [objects.categories[k] for k in ok]))
    return parts


def collect_rows(data: Path | list[Path], near_dm: float | None, progress: bool = True,
                 segments=None) -> tuple[PairRows, int]:
    """Every near pair of every scene of the folders, and the number of scenes."""
    stores = [Store(d) for d in as_folders(data)]
    keys = [(s, k) for s in stores for k in s.keys()]
    parts = []
    for index, (s, k) in enumerate(tqdm(keys, desc="pair rows", unit="scene",
                                        disable=not progress)):
        for part in scene_rows(s, k, near_dm, segments):
            part.scene[:] = index
            parts.append(part)
    return PairRows.concat(parts), len(keys)


def with_categories(rows: PairRows, read_categories: bool
                    ) -> tuple[np.ndarray, tuple[str, ...]]:
    """The trees' input: the geometry rows, with the one-hot categories appended over the
    sorted categories of the rows (the vocabulary, returned too) when ``read_categories``."""
    if not read_categories:
        return rows.rows, ()
    vocabulary = tuple(sorted({str(c) for c in rows.categories.reshape(-1)}))
    return np.concatenate([rows.rows, category_columns(rows.categories, vocabulary)], axis=1), \
        vocabulary


def fit_trees(rows: np.ndarray, targets: np.ndarray, config: TreeConfig, seed: int = 0
              ) -> TreeEnsemble:
    """Boosted trees on the rows; every pair label must occur (a tree for each)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    missing = sorted(set(range(1, NOREL + 1)) - set(np.unique(targets).tolist()))
    if missing:
        raise ValueError(f"the training pairs lack pair label(s) {missing}: the trees need "
                         f"related and unrelated pairs (more scenes, or scenes with stacks)")
    model = HistGradientBoostingClassifier(
        max_iter=config.max_iter, learning_rate=config.learning_rate,
        max_leaf_nodes=config.max_leaf_nodes, l2_regularization=config.l2_regularization,
        early_stopping=False, random_state=seed)
    model.fit(rows, targets)
    return from_sklearn(model)


def fit_second_pass(collected: PairRows, rows: np.ndarray, config: TreeConfig, seed: int = 0,
                    folds: int = 2) -> tuple[TreeEnsemble, float]:
    """The second pass, fitted on every row with the scene context of first passes that did
    not see the row's scene (each fitted on the other folds' scenes; the trees at run time
    never saw the scene either), and its log-loss on those rows."""
    fold = collected.scene % folds
    first = np.zeros((len(rows), 3))
    for f in tqdm(range(folds), desc="second pass: first passes per fold", unit="fold"):
        trees = fit_trees(rows[fold != f], collected.targets[fold != f], config, seed)
        first[fold == f] = trees.pair_probabilities(rows[fold == f])
    wide = np.concatenate([rows, collected.group_context(first)], axis=1)
    second = fit_trees(wide, collected.targets,
                       replace(config, max_iter=config.second_max_iter or config.max_iter), seed)
    return second, _log_loss(second, wide, collected.targets)


def _log_loss(trees: TreeEnsemble, rows: np.ndarray, targets: np.ndarray) -> float:
    if not len(rows):
        return 0.0
    p = trees.pair_probabilities(rows)[np.arange(len(rows)), targets - 1]
    return float(-np.log(np.clip(p, 1e-12, None)).mean())


def save_trees(path: Path, trees: TreeEnsemble, config: TreeConfig, metadata: dict,
               vocabulary: tuple[str, ...] = (), second: TreeEnsemble | None = None) -> None:
    state = {name: torch.as_tensor(np.asarray(value)) for name, value in trees.to_arrays().items()}
    if second is not None:
        state.update({f"{SECOND_PREFIX}{name}": torch.as_tensor(np.asarray(value))
                      for name, value in second.to_arrays().items()})
    config_dict = {"arch": "trees", "row_dim": row_width(vocabulary),
                   "categories": list(vocabulary), **config.to_dict(),
                   "second_pass": second is not None}
    save_checkpoint(path, Checkpoint(TREES_KIND, config_dict, state,
                                     metadata), half=False)  # thresholds must stay exact


def load_segments(objects_path: Path, merge: Path | str | None = "bundled"):
    """(crop classifier, merge step) whose depth segments give training rows, as the pipeline
    cuts them; a checkpoint of another kind is refused naming the file."""
    classifier, _ = load_object_model(objects_path)
    if not isinstance(classifier, CROP_CLASSIFIERS):
        raise CheckpointError(f"{objects_path}: kind: the trees' segment rows need a crop "
                              f"classifier checkpoint ('classifier' or 'classifier-ensemble')")
    return classifier, load_named_merge_net(merge)


def train_relation_trees(data: Path | list[Path], out: Path, config: TreeConfig = TreeConfig(),
                         seed: int = 0, command: str = "", progress: bool = True,
                         objects_path: Path | None = None, merge: Path | str | None = "bundled",
                         join_gate: Path | str | None = None) -> TrainReport:
    """Fit and save the trees. ``objects_path``: a crop classifier whose depth segments (cut
    with the ``merge`` step and step 5's ``join_gate``, None: the ungated join) add rows with
    the masks the pipeline will give; None: labelled objects only."""
    t0 = time.time()
    segments = None
    if objects_path is not None:
        classifier, merge_net = load_segments(objects_path, merge)
        segments = (classifier, merge_net, load_join_gate_for(join_gate, merge_net))
    collected, n_scenes = collect_rows(data, config.near_dm, progress, segments)
    rows, vocabulary = with_categories(collected, config.read_categories)
    targets = collected.targets
    trees = fit_trees(rows, targets, config, seed)
    second, second_loss = (fit_second_pass(collected, rows, config, seed)
                           if config.second_pass else (None, None))
    seconds = time.time() - t0
    counts = {int(k): int(v) for k, v in zip(*np.unique(targets, return_counts=True))}
    save_trees(out, trees, config, {
        "command": command, "seed": seed, "seconds": round(seconds, 1),
        "data_folders": [str(d) for d in as_folders(data)], "n_scenes": n_scenes,
        "n_pairs": int(len(rows)), "pairs_by_label": counts, "n_trees": int(len(trees.roots)),
        "rows_from": "labelled objects" + (" and depth segments" if segments else ""),
        "join_gate": None if segments is None or segments[2] is None else str(join_gate),
        **({} if second is None else {"second_pass_loss_out_of_fold": round(second_loss, 5)})},
        vocabulary, second)
    return TrainReport(Path(out), config.max_iter, seconds,
                       _log_loss(trees, rows, targets) if second is None else second_loss)
