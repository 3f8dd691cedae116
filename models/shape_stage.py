"""The per-object 3D stage of the pipeline: partial-view voxels → completed shape → grasp area
→ grasp point and PCA wrist angle (seed 004), each step timed.

An object whose points cannot define a grid (empty or one-pixel mask, no valid depth) gets an
ObjectShape with ``error`` set and nothing else, never an exception.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from annotator.voxel_grid import (VoxelGrid, VoxelGridError, finite_points, partial_view_voxels,
                                  seen_free_voxels, surface_voxels)

from .checkpoint import CheckpointError, load_checkpoint, load_state_strict
from .pca import PrincipalAxes, height_warning, principal_axes
from .shape_nets import ShapeNetConfig, build_shape_net

THRESHOLD = 0.5  # sigmoid > 0.5 is occupied / in contact (reference metric)
# The completion is averaged with its answer to the mirrored grid (the left–right flip of the
# image that training augments with; the viewing ray stays): +0.8 IoU points on val for twice
# one network pass (twelfth session, model card).
COMPLETION_MIRROR = True


@dataclass
class ObjectShape:
    object_id: int
    grid: VoxelGrid | None = None
    partial: np.ndarray | None = None  # (40,)³ bool, observed
    completed_prob: np.ndarray | None = None  # (40,)³ float32, sigmoid of the completion
    area_prob: np.ndarray | None = None  # (40,)³ float32, contact probability (surface only)
    grasp_point: np.ndarray | None = None  # (3,) world, centroid of the predicted area
    axes: PrincipalAxes | None = None
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    area_threshold: float = THRESHOLD  # the areas net's, chosen on a validation set
    completion_threshold: float = THRESHOLD  # the completion net's, chosen on a validation set

    @property
    def completed(self) -> np.ndarray | None:
        return None if self.completed_prob is None else self.completed_prob > self.completion_threshold

    @property
    def area(self) -> np.ndarray | None:
        return None if self.area_prob is None else self.area_prob > self.area_threshold

    def to_dict(self) -> dict:
        """JSON-ready: voxels as lists of [i, j, k] indices in ``grid``."""
        out: dict = {"id": self.object_id, "error": self.error, "warnings": list(self.warnings),
                     "timings_ms": {k: round(v, 2) for k, v in self.timings_ms.items()}}
        if self.grid is None:
            return out
        out["grid"] = self.grid.to_dict()
        for name, vox in (("partial_voxels", self.partial), ("completed_voxels", self.completed),
                          ("grasp_area_voxels", self.area)):
            if vox is not None:
                out[name] = np.argwhere(vox).tolist()
        if self.area_prob is not None:
            out["grasp_area_threshold"] = self.area_threshold
        if self.grasp_point is not None:
            out["grasp_point"] = np.round(self.grasp_point, 5).tolist()
        if self.axes is not None:
            out["pca"] = self.axes.to_dict()
            out["wrist_angle_deg"] = out["pca"]["wrist_angle_deg"]
            out["axis_ill_defined"] = self.axes.ill_defined
        return out


def load_shape_net(path: Path | str, kind: str) -> tuple[torch.nn.Module, ShapeNetConfig, dict]:
    ckpt = load_checkpoint(Path(path), "shape")
    try:
        config = ShapeNetConfig.from_dict(ckpt.config)
    except TypeError as exc:
        raise CheckpointError(f"{path}: config: does not describe a ShapeNetConfig ({exc})") from None
    if config.kind != kind:
        raise CheckpointError(f"{path}: config.kind: expected a {kind} network, got {config.kind!r}")
    net = build_shape_net(config)
    load_state_strict(net, ckpt, path)
    return net.eval(), config, ckpt.metadata


def calibrated_threshold(net: torch.nn.Module) -> float:
    """The threshold a completion or areas net was calibrated with on a validation set
    (occupancy or contact; 0.5 when it was not)."""
    config = getattr(net, "config", None)
    return float(getattr(config, "threshold", THRESHOLD))


def reads_seen_free(net: torch.nn.Module) -> bool:
    """Whether a completion net reads the seen-free channel besides the occupancy."""
    return int(getattr(getattr(net, "config", None), "in_channels", 1)) == 2


def completion_input(partial: np.ndarray, free: np.ndarray | None, net: torch.nn.Module
                     ) -> np.ndarray:
    """The completion net's input of (B, 40, 40, 40) grids: the occupancy alone, or stacked
    with the seen-free voxels (B, 2, 40, 40, 40) for a net that reads them."""
    if not reads_seen_free(net):
        return np.asarray(partial)
    if free is None:
        raise ValueError("this completion net reads the voxels the camera saw through; "
                         "it needs the scene's depth image")
    return np.stack([np.asarray(partial), np.asarray(free)], axis=1)


def as_net_input(grids: np.ndarray) -> torch.Tensor:
    """(B, 40, 40, 40) or (B, C, 40, 40, 40) bool/float grids → a (B, C, 40, 40, 40) float32
    tensor (one channel when the grids have none)."""
    x = torch.from_numpy(np.asarray(grids, dtype=np.float32))
    return x[:, None] if x.ndim == 4 else x


@torch.no_grad()
def predict_logits(net: torch.nn.Module, grids: np.ndarray, mirror: bool = False) -> np.ndarray:
    """(B, 40, 40, 40) or (B, C, 40, 40, 40) bool/float → (B, 40, 40, 40) float32
    probabilities; with ``mirror``, the mean with the net's answer to the grids flipped along
    their first spatial axis, flipped back."""
    x = as_net_input(grids)
    prob = torch.sigmoid(net(x))
    if mirror:
        prob = (prob + torch.sigmoid(net(x.flip(2))).flip(2)) / 2
    return prob[:, 0].numpy()


class ShapeStage:
    """``completion``/``areas``: loaded networks (areas may be None: then no grasp area, and
    the grasp point is the completed shape's centroid)."""

    def __init__(self, completion: torch.nn.Module, areas: torch.nn.Module | None = None,
                 mirror: bool = COMPLETION_MIRROR) -> None:
        self.completion = completion
        self.areas = areas
        self.mirror = mirror
        # each net's threshold, as calibrated on validation scenes (read once, not per object)
        self.completion_threshold = calibrated_threshold(completion)
        self.area_threshold = calibrated_threshold(areas) if areas is not None else THRESHOLD

    @classmethod
    def from_checkpoints(cls, completion: Path | str, areas: Path | str | None = None
                         ) -> "ShapeStage":
        net, _, _ = load_shape_net(completion, "completion")
        area_net = load_shape_net(areas, "areas")[0] if areas is not None else None
        return cls(net, area_net)

    def run(self, object_id: int, points_world: np.ndarray, T_world_camera: np.ndarray,
            depth_m: np.ndarray | None = None, K: np.ndarray | None = None) -> ObjectShape:
        """``depth_m`` (the whole depth image) and ``K``: needed by a completion net that reads
        the seen-free voxels; without them such a net gives an ObjectShape with ``error``."""
        shape = ObjectShape(object_id)
        t = time.perf_counter()
        try:
            grid, partial = partial_view_voxels(points_world, T_world_camera)
        except VoxelGridError as exc:
            shape.error = str(exc)
            return shape
        free = None
        if reads_seen_free(self.completion):
            if depth_m is None or K is None:
                shape.error = ("the completion net reads the voxels the camera saw through, "
                               "which needs the scene's depth image and camera")
                return shape
            free = seen_free_voxels(grid, depth_m, K, T_world_camera, partial)
        shape.grid, shape.partial = grid, partial
        shape.timings_ms["voxelize"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        inputs = completion_input(partial[None], None if free is None else free[None],
                                  self.completion)
        shape.completed_prob = predict_logits(self.completion, inputs, self.mirror)[0]
        shape.completion_threshold = self.completion_threshold
        completed = shape.completed
        if not completed.any():  # nothing above threshold: keep what was observed
            completed = partial
            shape.warnings.append("completion predicted no voxel; using the observed voxels")
        shape.timings_ms["complete"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        centres = grid.voxel_centers(completed)
        if self.areas is not None:
            prob = predict_logits(self.areas, completed[None])[0]
            prob[~surface_voxels(completed)] = 0.0  # contacts live on the surface
            shape.area_prob = prob
            shape.area_threshold = self.area_threshold
            area = shape.area
            if area.any():
                shape.grasp_point = grid.voxel_centers(area).mean(axis=0)
            else:
                shape.warnings.append("no grasp area predicted; grasp point = shape centroid")
            shape.timings_ms["areas"] = (time.perf_counter() - t) * 1e3
        if shape.grasp_point is None:
            shape.grasp_point = centres.mean(axis=0)
        t = time.perf_counter()
        shape.axes = principal_axes(centres) if len(centres) >= 2 else None
        if shape.axes is not None and shape.axes.ill_defined:
            shape.warnings.append(f"principal axis ill-defined (λ2/λ1 = {shape.axes.axis_ratio:.2f});"
                                  " no wrist angle")
        warning = height_warning(shape.grasp_point)
        if warning:
            shape.warnings.append(warning)
        shape.timings_ms["pca"] = (time.perf_counter() - t) * 1e3
        shape.timings_ms["total"] = sum(shape.timings_ms.values())
        return shape


def object_world_points(points: list[np.ndarray]) -> list[np.ndarray]:
    """Finite points of each object (NaN depth readings dropped)."""
    return [finite_points(p) for p in points]
