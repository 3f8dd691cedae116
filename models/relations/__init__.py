"""Relation heads on OP2L pair features: VMRN, GVMRN, GSAGED (and filtering for GVMRN)."""
from .model import ARCHS, PairOutput, RelationConfig, RelationNet, build_head, pair_probabilities

__all__ = ["ARCHS", "PairOutput", "RelationConfig", "RelationNet", "build_head", "pair_probabilities"]
