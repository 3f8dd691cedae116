"""How unsure a relation model is about a scene: the mean entropy of its pair distributions.

Used to order unlabelled scenes "most uncertain first", so labelling effort goes where the model
is weakest (uncertainty sampling, as in active learning).
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def pair_entropies(probs: np.ndarray) -> np.ndarray:
    """Entropy (nats) of each unordered pair's distribution over [FATHER, CHILD, NOREL], read
    from ``probs[i, j]`` with i < j (converse-combined probabilities describe a pair the same
    way from both sides). Shape (n·(n−1)/2,)."""
    p = np.asarray(probs, dtype=np.float64)
    n = len(p)
    if n < 2:
        return np.zeros(0)
    iu = np.triu_indices(n, 1)
    q = np.clip(p[iu], 1e-12, 1.0)
    q = q / q.sum(axis=1, keepdims=True)
    return -(q * np.log(q)).sum(axis=1)


def mean_pair_entropy(probs: np.ndarray) -> float:
    """Mean pair entropy of a scene; 0 for a scene with fewer than two objects (nothing to
    relate, nothing to be unsure about)."""
    e = pair_entropies(probs)
    return float(e.mean()) if len(e) else 0.0


def most_uncertain_first(uncertainty: Mapping[str, float]) -> list[str]:
    """Scene keys by decreasing uncertainty; ties by key, so the order is deterministic."""
    return sorted(uncertainty, key=lambda k: (-uncertainty[k], k))
