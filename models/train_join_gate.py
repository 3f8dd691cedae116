"""``stacklens train join-gate``: fit step 5's gate (``models.join_gate``) on generated scenes.

Each training scene is cut as the pipeline cuts it up to step 5 (the bundled crop classifier's
segment settings, the learned merge, the crease split); every candidate join across an
occluder (``occluder_join_candidates`` without the common-occluder condition) becomes a row of
``JOIN_FEATURES``, labelled "one object" when both segments are mostly the same labelled
instance. False joins are rare (about 1 in 70 in the 2–5-object training sets), so they weigh
``false_weight`` times more in the fit.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from annotator import Store

from .depth_segments import SegmentConfig, occluder_join_candidates, segments_before_join
from .flat_forest import forest_from_sklearn
from .join_gate import DEFAULT_THRESHOLD, JOIN_FEATURES, JoinGate, candidate_rows, save_join_gate

ROUNDS = 200
LEARNING_RATE = 0.05
LEAVES = 15
MIN_LEAF = 10
FALSE_WEIGHT = 20.0


@dataclass
class GateExamples:
    rows: np.ndarray  # (n, len(JOIN_FEATURES))
    same: np.ndarray  # (n,) bool: both segments are one labelled object
    scenes: int


def majority_instance(instances: np.ndarray, mask: np.ndarray) -> int:
    """The labelled instance most of ``mask`` shows (0: none)."""
    values = instances[mask]
    values = values[values > 0]
    return int(np.bincount(values).argmax()) if values.size else 0


def scene_examples(scene, cfg: SegmentConfig, merge_net) -> tuple[np.ndarray, np.ndarray]:
    """One scene's candidate rows and their labels."""
    instances = scene.instances()
    if instances is None:  # the labels of the joins come from the instance masks
        raise ValueError(f"{scene.root}: images.instances: an instance mask (generated "
                         "scenes have one) to label the candidate joins")
    cut = segments_before_join(scene.rgb(), scene.depth_m(), scene.camera, cfg, merge_net)
    if cut is None:
        return np.zeros((0, len(JOIN_FEATURES))), np.zeros(0, bool)
    p, labels = cut
    candidates = occluder_join_candidates(labels, p.depth, p.rgb, cfg, common_front=False)
    if not candidates:
        return np.zeros((0, len(JOIN_FEATURES))), np.zeros(0, bool)
    instances = instances[p.window]
    owner = {s: majority_instance(instances, labels == s)
             for s in {c.a for c in candidates} | {c.b for c in candidates}}
    same = np.array([owner[c.a] == owner[c.b] > 0 for c in candidates])
    return candidate_rows(labels, p, scene.camera, candidates), same


def collect_examples(folders: list[Path], cfg: SegmentConfig, merge_net,
                     progress: bool = True) -> GateExamples:
    rows, same, scenes = [], [], 0
    for folder in folders:
        store = Store(folder)
        for key in tqdm(store.keys(), desc=f"join candidates {Path(folder).name}", unit="scene",
                        file=sys.stderr, disable=not progress):
            scene, _ = store.load(key)
            r, s = scene_examples(scene, cfg, merge_net)
            rows.append(r)
            same.append(s)
            scenes += 1
    if not rows:
        return GateExamples(np.zeros((0, len(JOIN_FEATURES))), np.zeros(0, bool), 0)
    return GateExamples(np.concatenate(rows), np.concatenate(same), scenes)


def fit_gate(examples: GateExamples, seed: int = 0, rounds: int = ROUNDS,
             false_weight: float = FALSE_WEIGHT, threshold: float = DEFAULT_THRESHOLD
             ) -> JoinGate:
    from sklearn.ensemble import HistGradientBoostingClassifier

    if len(set(examples.same.tolist())) < 2:
        raise ValueError("join gate: the training scenes need both true and false candidate "
                         f"joins (got {int(examples.same.sum())} true of {len(examples.same)})")
    model = HistGradientBoostingClassifier(max_iter=rounds, learning_rate=LEARNING_RATE,
                                           max_leaf_nodes=LEAVES, min_samples_leaf=MIN_LEAF,
                                           early_stopping=False, random_state=seed)
    model.fit(examples.rows, examples.same.astype(int),
              sample_weight=np.where(examples.same, 1.0, false_weight))
    return JoinGate(forest_from_sklearn(model), threshold)


def train_join_gate(data: list[Path], out: Path, cfg: SegmentConfig, merge_net, seed: int = 0,
                    command: str = "", rounds: int = ROUNDS, progress: bool = True) -> dict:
    """Collect, fit, save; the summary that ``stacklens train join-gate`` prints."""
    t = time.perf_counter()
    examples = collect_examples(data, cfg, merge_net, progress)
    gate = fit_gate(examples, seed, rounds)
    seconds = time.perf_counter() - t
    summary = {"scenes": examples.scenes, "candidates": int(len(examples.same)),
               "false_joins": int((~examples.same).sum()), "seconds": round(seconds, 1)}
    save_join_gate(out, gate, {"command": command, "data": [str(d) for d in data],
                               "seed": seed, "rounds": rounds, "false_weight": FALSE_WEIGHT,
                               "merge": "learned" if merge_net is not None else "rule",
                               **summary})
    return summary
