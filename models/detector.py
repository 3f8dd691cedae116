"""Object detector: torchvision Faster R-CNN on a MobileNetV3-Large FPN backbone, RGB or RGB-D.

Small enough to train from scratch on a CPU (no pretrained weights can be downloaded here):
images are resized to 320×240, the FPN has 128 channels and the box head 256 units.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from torch import nn
from torchvision.models import mobilenet_v3_large
from torchvision.models.detection import FasterRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.ops import MultiScaleRoIAlign
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

# MobileNetV3-Large feature stages used by the FPN: strides 8, 16, 32.
RETURN_LAYERS = {"6": "0", "12": "1", "16": "2"}
IN_CHANNELS = [40, 112, 960]
FEATURE_NAMES = ["0", "1", "2"]


@dataclass
class DetectorConfig:
    categories: list[str]
    input: str = "rgb"  # "rgb" or "rgbd"
    min_size: int = 240
    max_size: int = 320
    fpn_channels: int = 128
    representation: int = 256
    score_threshold: float = 0.05
    nms_threshold: float = 0.3  # the reference evaluation's per-class NMS
    anchor_sizes: list[int] = field(default_factory=lambda: [16, 32, 64, 128])
    # Training-time sampling sized for scenes of at most ~20 objects: torchvision's defaults
    # (2000 proposals, 512 RoIs per image) are made for COCO and cost 2.4× the time per step
    # here with no objects left to find (measured: 2.1 → 0.9 s per batch of 4 on 2 cores).
    rpn_pre_nms_train: int = 1000
    rpn_post_nms_train: int = 600
    roi_batch_per_image: int = 128

    @property
    def in_channels(self) -> int:
        return 4 if self.input == "rgbd" else 3

    def to_dict(self) -> dict:
        return asdict(self)


def build_backbone(config: DetectorConfig) -> BackboneWithFPN:
    features = mobilenet_v3_large(weights=None).features
    if config.in_channels != 3:
        first = features[0][0]
        features[0][0] = nn.Conv2d(config.in_channels, first.out_channels, first.kernel_size,
                                   first.stride, first.padding, bias=False)
    return BackboneWithFPN(features, RETURN_LAYERS, IN_CHANNELS, config.fpn_channels,
                           extra_blocks=LastLevelMaxPool())


def build_detector(config: DetectorConfig) -> FasterRCNN:
    """Faster R-CNN with ``len(categories) + 1`` classes (0 = background)."""
    if config.input not in ("rgb", "rgbd"):
        raise ValueError(f"detector input must be 'rgb' or 'rgbd', got {config.input!r}")
    backbone = build_backbone(config)
    n_levels = len(FEATURE_NAMES) + 1  # + the max-pool level
    sizes = tuple((s,) for s in config.anchor_sizes[:n_levels])
    anchors = AnchorGenerator(sizes, ((0.5, 1.0, 2.0),) * n_levels)
    mean = [0.485, 0.456, 0.406] + ([0.5] if config.in_channels == 4 else [])
    std = [0.229, 0.224, 0.225] + ([0.25] if config.in_channels == 4 else [])
    return FasterRCNN(
        backbone, num_classes=None, min_size=config.min_size, max_size=config.max_size,
        image_mean=mean, image_std=std, rpn_anchor_generator=anchors,
        box_roi_pool=MultiScaleRoIAlign(FEATURE_NAMES, 7, 2),
        box_head=TwoMLPHead(config.fpn_channels * 49, config.representation),
        box_predictor=FastRCNNPredictor(config.representation, len(config.categories) + 1),
        box_score_thresh=config.score_threshold, box_nms_thresh=config.nms_threshold,
        box_detections_per_img=30,
        rpn_pre_nms_top_n_train=config.rpn_pre_nms_train,
        rpn_post_nms_top_n_train=config.rpn_post_nms_train,
        box_batch_size_per_image=config.roi_batch_per_image)
