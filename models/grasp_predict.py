"""Grasp prediction on a scene: network maps → rectangles → per object, lifted to 3D.

Each rectangle belongs to the object under its centre (the instance mask with ground-truth
objects; otherwise the smallest box containing it, as for detections). An object that no
quality peak falls on still gets its best pixel (``from_peak`` False), so every visible object
has a top-1 grasp to show and to score.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from annotator import Camera, Grasp

from .checkpoint import CheckpointError, load_checkpoint, load_state_strict
from .grasp_input import CropWindow, averaged_output, network_input, scene_crop
from .grasp_maps import GraspMaps, PostprocessConfig, detect_grasps, grasp_at, postprocess
from .grasp_nets import ARCHS, GraspNetConfig, build_grasp_net
from .grasp_pose import GraspLiftError, GripperPose, jaw_pixels, lift_grasp
from .hand_fit import TABLE_TOLERANCE_M, HandFit, HandGeometry, fit_grasp
from .loading import CHECKPOINT_DIR

GRASPS_PER_OBJECT = 3
# test-time views per network (see averaged_output), chosen on the val split's 300 scenes of
# data/grasps/val_more (twelfth session, model card): GR-ConvNet gains with quarter turns,
# GG-CNN only with the mirror
DEFAULT_VIEWS = {"grconvnet": 4, "ggcnn": 2}
# the bundled name of both bundled networks together, their maps averaged (GraspEnsemble);
# the default grasp predictor of the app, `predict` and `eval grasps`: chosen on val_more
# (sixteenth session, model card), where it scores 5.8 points more per object than GR-ConvNet
# alone (on the held-out objects of test_more 1.2 points more, and 2.4 fewer per image)
ENSEMBLE = "ensemble"
MEMBER_SEPARATOR = "+"  # "a.pt+ggcnn": an ensemble of these networks (as its name is shown)
DEFAULT_GRASPS = ENSEMBLE
PANDA_JAW_M = HandGeometry.pad_width_m  # the finger pads' extent across the closing axis
FIT_STRIDE = 2  # depth pixels sampled for the hand fit (every second row and column)


def bundled_grasp_net(name: str) -> Path:
    return CHECKPOINT_DIR / f"{name}.pt"


def load_grasp_net(path: Path | str) -> tuple[torch.nn.Module, GraspNetConfig, dict]:
    """A grasp checkpoint by path, or a bundled one by arch name ("grconvnet", "ggcnn"); the
    ensemble of both is :meth:`GraspPredictor.load`'s."""
    path = bundled_grasp_net(str(path)) if str(path) in ARCHS else Path(path)
    ckpt = load_checkpoint(path, "grasps")
    try:
        config = GraspNetConfig(**ckpt.config)
        model = build_grasp_net(config)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: config: does not describe a grasp network ({exc})") from None
    load_state_strict(model, ckpt, path)
    return model.eval(), config, ckpt.metadata


@dataclass
class PredictedGrasp:
    rect: Grasp  # image pixels
    quality: float
    object_id: int | None  # None: the centre lies on no object
    from_peak: bool = True  # False: the object's best pixel, below the peak threshold
    pose: GripperPose | None = None
    lift_error: str | None = None
    fit: HandFit | None = None  # the open hand checked against the depth points (hand_fit)

    def to_dict(self) -> dict:
        r = self.rect
        return {"rect": {"cx": round(r.cx, 2), "cy": round(r.cy, 2), "w": round(r.w, 2),
                         "h": round(r.h, 2), "theta_deg": round(r.theta_deg, 2)},
                "quality": round(self.quality, 4), "object": self.object_id,
                "from_peak": self.from_peak,
                "pose": self.pose.to_dict() if self.pose is not None else None,
                **({"lift_error": self.lift_error} if self.lift_error else {}),
                **({"hand_fit": self.fit.to_dict()} if self.fit is not None else {})}


def first_fitted(grasps: list[PredictedGrasp]) -> PredictedGrasp | None:
    """The first of ``grasps`` (best first) that the hand fits around, or None."""
    return next((g for g in grasps if g.fit is not None and g.fit.fits), None)


@dataclass
class GraspPrediction:
    grasps: list[PredictedGrasp]  # every quality peak, best first
    per_object: dict[int, list[PredictedGrasp]]  # best first; [] when the object is not visible
    window: CropWindow
    maps: GraspMaps  # network resolution, post-processed
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def top1(self) -> PredictedGrasp | None:
        return self.grasps[0] if self.grasps else None

    def top1_of(self, object_id: int) -> PredictedGrasp | None:
        found = self.per_object.get(object_id) or []
        return found[0] if found else None

    def fitted_of(self, object_id: int) -> PredictedGrasp | None:
        """The object's best grasp that the hand fits around (needs ``predict(hand=…)``)."""
        return first_fitted(self.per_object.get(object_id) or [])

    @property
    def top1_fitted(self) -> PredictedGrasp | None:
        """The image's best grasp, over every object, that the hand fits around (needs
        ``predict(hand=…)``), or None: the grasp a robot would execute first, where
        :attr:`top1` may be a peak on an object wider than the open hand."""
        ranked = sorted((g for gs in self.per_object.values() for g in gs),
                        key=lambda g: -g.quality)  # stable: each object's own order stays
        return first_fitted(ranked)

    def to_dict(self) -> dict:
        return {str(k): [g.to_dict() for g in v] for k, v in self.per_object.items()}


class GraspPredictor:
    """A grasp network with its input cropping and reference post-processing."""

    def __init__(self, model: torch.nn.Module, config: GraspNetConfig,
                 post: PostprocessConfig = PostprocessConfig(), approach: str = "table",
                 jaw_m: float | None = PANDA_JAW_M, views: int = 1) -> None:
        """``jaw_m``: each rectangle's jaw size is the hand's pad width in metres at the
        grasp's depth, as the simulated labels draw it; None keeps the reference's
        opening / 2. ``views``: the network's maps are averaged over this many turned and
        mirrored copies of its input (1: the input alone; :func:`averaged_output`)."""
        self.model, self.config, self.post, self.approach = model.eval(), config, post, approach
        self.jaw_m = jaw_m
        self.views = views

    @classmethod
    def load(cls, path: Path | str = DEFAULT_GRASPS, **kwargs) -> "GraspPredictor":
        """The checkpoint ``path`` (or a bundled name: "grconvnet", "ggcnn", or "ensemble"
        for both, see :class:`GraspEnsemble`) with its network's default test-time views
        (:data:`DEFAULT_VIEWS`) unless ``views`` is given. Names joined by "+" (e.g.
        ``my-grconvnet.pt+ggcnn``) are an ensemble of those networks."""
        if str(path) == ENSEMBLE:
            return GraspEnsemble.load_bundled(**kwargs)
        if MEMBER_SEPARATOR in str(path) and not Path(path).exists():
            return GraspEnsemble.load_members(str(path).split(MEMBER_SEPARATOR), **kwargs)
        model, config, _ = load_grasp_net(path)
        if kwargs.get("views") is None:
            kwargs["views"] = DEFAULT_VIEWS.get(config.arch, 1)
        return cls(model, config, **kwargs)

    @property
    def name(self) -> str:
        return self.config.arch

    @property
    def reads_rgb(self) -> bool:
        """Whether :meth:`predict` needs the colour image (else ``rgb`` may be None)."""
        return self.config.input == "rgbd"

    @torch.no_grad()
    def maps(self, rgb: np.ndarray | None, depth_m: np.ndarray, camera: Camera,
             window: CropWindow) -> GraspMaps:
        return postprocess(self.raw_output(rgb, depth_m, camera, window), self.post,
                           self.config.max_width_px)

    @torch.no_grad()
    def raw_output(self, rgb: np.ndarray | None, depth_m: np.ndarray, camera: Camera,
                   window: CropWindow) -> np.ndarray:
        """The network's (4, S, S) maps on the crop, averaged over its test-time views."""
        x = network_input(rgb, depth_m, camera, window, self.config.input)
        return averaged_output(self._run, x, self.views)

    def _run(self, x: np.ndarray) -> np.ndarray:
        return self.model(torch.from_numpy(x)[None])[0].numpy()

    def predict(self, rgb: np.ndarray | None, depth_m: np.ndarray, camera: Camera,
                boxes: np.ndarray, object_ids: list[int], instances: np.ndarray | None = None,
                instance_ids: list[int | None] | None = None, lift: bool = True,
                hand: HandGeometry | None = None) -> GraspPrediction:
        """Grasps for the objects ``object_ids`` with ``boxes`` (n, 4); ``instances`` (an
        instance image) and ``instance_ids`` assign them by mask instead of by box. With
        ``lift``, every kept grasp is also lifted to a 3D pose; with a ``hand`` too, each
        object's lifted grasps are fitted to that hand against the depth points
        (:func:`models.hand_fit.fit_grasp`; :meth:`GraspPrediction.fitted_of`)."""
        t0 = time.perf_counter()
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        depth_m = np.asarray(depth_m, dtype=np.float32)
        window = scene_crop(boxes, depth_m.shape, self.config.input_size, self.config.crop_margin)
        maps = self.maps(rgb, depth_m, camera, window)
        t_net = time.perf_counter()
        owner = _owner_image(depth_m.shape, boxes, object_ids, instances, instance_ids)
        found = [PredictedGrasp(window.to_image(g), q, None) for g, q in detect_grasps(maps, self.post)]
        for g in found:
            g.object_id = _owner_at(owner, g.rect)
        if not found:  # nothing above the threshold: the best pixel is still the top-1
            r, c = np.unravel_index(int(np.argmax(maps.quality)), maps.quality.shape)
            found = [PredictedGrasp(window.to_image(grasp_at(maps, r, c)), float(maps.quality[r, c]),
                                    None, from_peak=False)]
            found[0].object_id = _owner_at(owner, found[0].rect)
        per_object: dict[int, list[PredictedGrasp]] = {}
        for oid in object_ids:
            mine = [g for g in found if g.object_id == oid][:GRASPS_PER_OBJECT]
            if not mine:
                best = _best_pixel_on(maps, window, owner == oid)
                if best is not None:
                    mine = [PredictedGrasp(best[0], best[1], oid, from_peak=False)]
            per_object[oid] = mine
        unique = {id(g): g for gs in [found, *per_object.values()] for g in gs}.values()
        if self.jaw_m is not None:
            for g in unique:
                g.rect = _with_jaw(g.rect, depth_m, camera, self.jaw_m)
        if lift:
            for g in unique:
                try:
                    g.pose = lift_grasp(g.rect, depth_m, camera, self.approach)
                except GraspLiftError as exc:
                    g.lift_error = str(exc)
            if hand is not None:
                _fit_to_hand(per_object, owner, depth_m, camera, hand)
        t1 = time.perf_counter()
        return GraspPrediction(found, per_object, window, maps,
                               {"network": (t_net - t0) * 1e3, "grasps": (t1 - t0) * 1e3})


class GraspEnsemble(GraspPredictor):
    """Several grasp networks on the same crop, their maps averaged before the post-processing
    (each over its own test-time views; cos 2θ and sin 2θ are averaged, so the angle stays
    right). The bundled GR-ConvNet and GG-CNN together score better per object than either
    alone on val_more (model card, sixteenth session). The members must share the crop: the
    same input size, crop margin and width normalisation."""

    def __init__(self, members: list[GraspPredictor], post: PostprocessConfig = PostprocessConfig(),
                 approach: str = "table", jaw_m: float | None = PANDA_JAW_M) -> None:
        if not members:
            raise ValueError("an ensemble needs at least one grasp network")
        crop = {(m.config.input_size, m.config.crop_margin, m.config.max_width_px) for m in members}
        if len(crop) > 1:
            raise ValueError("the ensemble's networks must share input size, crop margin and "
                             f"width normalisation, got {sorted(crop)}")
        first = members[0]
        super().__init__(first.model, first.config, post, approach, jaw_m, first.views)
        self.members = members
        self.views = [m.views for m in members]  # reported; each member runs its own

    @classmethod
    def load_bundled(cls, views: int | None = None, **kwargs) -> "GraspEnsemble":
        """The bundled networks (:data:`ARCHS`), each with ``views`` test-time views or its
        default ones."""
        return cls.load_members(list(ARCHS), views, **kwargs)

    @classmethod
    def load_members(cls, specs: list[str], views: int | None = None, **kwargs
                     ) -> "GraspEnsemble":
        """The networks ``specs`` (checkpoint paths or bundled names), each with ``views``
        test-time views or its default ones."""
        if any(not spec or spec == ENSEMBLE for spec in specs):
            raise CheckpointError(f"{MEMBER_SEPARATOR.join(specs)}: an ensemble's members are "
                                  "checkpoints or the names grconvnet / ggcnn")
        return cls([GraspPredictor.load(spec, views=views) for spec in specs], **kwargs)

    @property
    def name(self) -> str:
        return "+".join(m.name for m in self.members)

    @property
    def reads_rgb(self) -> bool:
        return any(m.reads_rgb for m in self.members)

    @torch.no_grad()
    def raw_output(self, rgb: np.ndarray | None, depth_m: np.ndarray, camera: Camera,
                   window: CropWindow) -> np.ndarray:
        return np.mean([m.raw_output(rgb, depth_m, camera, window) for m in self.members], axis=0)


def _with_jaw(rect: Grasp, depth_m: np.ndarray, camera: Camera, jaw_m: float) -> Grasp:
    try:
        return replace(rect, h=jaw_pixels(rect, depth_m, camera, jaw_m))
    except GraspLiftError:  # no depth under it: the reference jaw stays (the lift reports why)
        return rect


def _fit_to_hand(per_object: dict[int, list[PredictedGrasp]], owner: np.ndarray,
                 depth_m: np.ndarray, camera: Camera, hand: HandGeometry) -> None:
    from annotator.geometry import depth_to_points_world

    points, flat = depth_to_points_world(depth_m, camera, FIT_STRIDE)
    owners = owner.reshape(-1)[flat]
    # the table is most of the image and never an obstacle: drop it once, not per grasp
    above = np.isfinite(points).all(axis=1) & (points[:, 2] > TABLE_TOLERANCE_M)
    points, owners = points[above], owners[above]
    for oid, grasps in per_object.items():
        for g in grasps:
            if g.pose is not None:
                g.fit = fit_grasp(g.pose, owners == oid, points, hand)


def _owner_image(shape: tuple[int, int], boxes: np.ndarray, object_ids: list[int],
                 instances: np.ndarray | None, instance_ids: list[int | None] | None) -> np.ndarray:
    """(H, W) object id per pixel, 0 = none: from the instance masks when every object has one,
    else from the boxes (a pixel in several boxes goes to the smallest)."""
    owner = np.zeros(shape, np.int64)
    if instances is not None and instance_ids is not None and all(i is not None for i in instance_ids):
        for oid, inst in zip(object_ids, instance_ids):
            owner[instances == inst] = oid
        return owner
    h, w = shape
    order = np.argsort([-(b[2] - b[0]) * (b[3] - b[1]) for b in boxes], kind="stable")
    for k in order:  # largest first, so smaller boxes overwrite
        x1, y1, x2, y2 = boxes[k]
        if not np.isfinite(boxes[k]).all():
            continue
        owner[max(int(np.ceil(y1)), 0):min(int(np.ceil(y2)), h),
              max(int(np.ceil(x1)), 0):min(int(np.ceil(x2)), w)] = object_ids[k]
    return owner


def _owner_at(owner: np.ndarray, g: Grasp) -> int | None:
    x, y = int(round(g.cx)), int(round(g.cy))
    h, w = owner.shape
    if 0 <= x < w and 0 <= y < h and owner[y, x] > 0:
        return int(owner[y, x])
    return None


def _best_pixel_on(maps: GraspMaps, window: CropWindow, mask: np.ndarray) -> tuple[Grasp, float] | None:
    """The object's highest-quality pixel inside the crop, or None when none of it is there."""
    if not mask.any():
        return None
    S = window.size
    m = cv2.warpAffine(mask.astype(np.uint8), window.affine(), (S, S), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    if not m.any():  # smaller than a network pixel: its centre pixel
        ys, xs = np.nonzero(mask)
        g = window.to_network(Grasp(float(xs.mean()), float(ys.mean()), 1, 1, 0))
        r, c = int(round(g.cy)), int(round(g.cx))
        if not (0 <= r < S and 0 <= c < S):
            return None
        m[r, c] = True
    q = np.where(m, maps.quality, -np.inf)
    r, c = np.unravel_index(int(np.argmax(q)), q.shape)
    return window.to_image(grasp_at(maps, r, c)), float(maps.quality[r, c])
