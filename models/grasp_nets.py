"""Generative grasp networks: GG-CNN (depth) and GR-ConvNet (RGB-D), one factory, one config.

Both map a (C, S, S) image to four maps at input resolution: quality, cos 2θ, sin 2θ, width.
Layer shapes follow reference/grasp-nets.md; the last map is resized to the input size so any
input size works (the original paddings assume 300 or 224).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

ARCHS = ("grconvnet", "ggcnn")


@dataclass(frozen=True)
class GraspNetConfig:
    arch: str = "grconvnet"
    channels: int = 16  # GR-ConvNet width (reference: 32); GG-CNN is fixed at 32-16-8
    input_size: int = 160  # square network input in pixels
    dropout: float = 0.1  # GR-ConvNet, before the heads
    max_width_px: float = 150.0  # width target normalisation, network pixels
    crop_margin: float = 0.15  # scene crop: union of object boxes grown by this share
    # False: the reference loss, every map on every pixel. True: cos 2θ, sin 2θ and width only
    # where a grasp is (quality still everywhere) — with few positives and short CPU training
    # the reference loss learns angle 0 everywhere (the background's target), see the notes.
    grasp_pixels_only: bool = False

    @property
    def input(self) -> str:
        return "depth" if self.arch == "ggcnn" else "rgbd"

    @property
    def in_channels(self) -> int:
        return 1 if self.input == "depth" else 4

    def to_dict(self) -> dict:
        return asdict(self)


class GGCNN(nn.Module):
    """Conv 9/3 → 32, 5/2 → 16, 3/2 → 8; transposed 3/2 → 8, 5/2 → 16, 9/3 → 32; 2×2 heads."""

    def __init__(self, in_channels: int = 1) -> None:
        super().__init__()
        self.encoder = nn.Sequential(
            nn.Conv2d(in_channels, 32, 9, stride=3, padding=3), nn.ReLU(inplace=True),
            nn.Conv2d(32, 16, 5, stride=2, padding=2), nn.ReLU(inplace=True),
            nn.Conv2d(16, 8, 3, stride=2, padding=1), nn.ReLU(inplace=True))
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(8, 8, 3, stride=2, padding=1, output_padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(8, 16, 5, stride=2, padding=2, output_padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(16, 32, 9, stride=3, padding=3, output_padding=1), nn.ReLU(inplace=True))
        self.heads = nn.Conv2d(32, 4, 2)  # the four 2×2 heads as one convolution

    def forward(self, x: Tensor) -> Tensor:
        out = self.heads(self.decoder(self.encoder(x)))
        return _to_size(out, x.shape[-2:])


class ResidualBlock(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1), nn.BatchNorm2d(channels), nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1), nn.BatchNorm2d(channels))

    def forward(self, x: Tensor) -> Tensor:
        return x + self.body(x)


def _conv_bn(cin: int, cout: int, k: int, stride: int, padding: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, padding), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


def _deconv_bn(cin: int, cout: int, k: int, stride: int, padding: int, out_pad: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, k, stride, padding, out_pad),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class GRConvNet(nn.Module):
    """Conv 9×9 + BN, two stride-2 4×4 convs + BN, five residual blocks, three transposed
    convs back to full resolution, dropout, 2×2 heads."""

    def __init__(self, in_channels: int = 4, channels: int = 32, dropout: float = 0.1) -> None:
        super().__init__()
        c = channels
        self.encoder = nn.Sequential(_conv_bn(in_channels, c, 9, 1, 4), _conv_bn(c, 2 * c, 4, 2, 1),
                                     _conv_bn(2 * c, 4 * c, 4, 2, 1))
        self.residual = nn.Sequential(*[ResidualBlock(4 * c) for _ in range(5)])
        self.decoder = nn.Sequential(_deconv_bn(4 * c, 2 * c, 4, 2, 1, 1),
                                     _deconv_bn(2 * c, c, 4, 2, 2, 1),
                                     nn.ConvTranspose2d(c, c, 9, 1, 4))
        self.dropout = nn.Dropout(dropout)
        self.heads = nn.Conv2d(c, 4, 2)

    def forward(self, x: Tensor) -> Tensor:
        out = self.heads(self.dropout(self.decoder(self.residual(self.encoder(x)))))
        return _to_size(out, x.shape[-2:])


def _to_size(out: Tensor, size) -> Tensor:
    if tuple(out.shape[-2:]) == tuple(size):
        return out
    return F.interpolate(out, size=tuple(size), mode="bilinear", align_corners=False)


def build_grasp_net(config: GraspNetConfig) -> nn.Module:
    if config.arch == "ggcnn":
        return GGCNN(config.in_channels)
    if config.arch == "grconvnet":
        return GRConvNet(config.in_channels, config.channels, config.dropout)
    raise ValueError(f"arch: expected one of {', '.join(ARCHS)}, got {config.arch!r}")


def grasp_loss(pred: Tensor, target: Tensor, arch: str, grasp_pixels_only: bool = False) -> Tensor:
    """Sum of the four per-map losses: MSE (GG-CNN) or smooth L1 (GR-ConvNet); with
    ``grasp_pixels_only`` the angle and width terms average over grasp pixels only."""
    fn = F.mse_loss if arch == "ggcnn" else F.smooth_l1_loss
    loss = fn(pred[:, 0], target[:, 0])
    inside = target[:, 0] > 0
    for k in range(1, 4):
        if not grasp_pixels_only:
            loss = loss + fn(pred[:, k], target[:, k])
        elif inside.any():
            loss = loss + fn(pred[:, k][inside], target[:, k][inside])
    return loss
