"""3D U-Nets of seed 004: BNSC shape completion and OGAG grasp areas on 40³ voxel grids.

A BNSC block (seed 004 §2.4.2) is conv 4³ → C, bottleneck 1³ → C/4, conv 4³ → C/4,
bottleneck 1³ → C, batch norm after each, with a skip connection around the block. The paper
uses C = 64; the default widths here are scaled down so a forward pass on one object takes tens
of milliseconds on a laptop CPU (the configs record the widths, so a wider model is a flag away).

- ShapeCompletionNet: two BNSC blocks + two max-pools down, two BNSC blocks + two
  up-samplings up, U-Net skips (concatenation), one logit per voxel.
- GraspAreaNet (OGAG, seed 004 Fig. 2): conv 4³ in, two BNSC, max-pool, two BNSC, up-sample,
  two BNSC on the concatenated skip, conv 4³ → one logit per voxel (contact / no contact).
- widen_shape_net: a trained net copied into a wider one that answers exactly the same, so
  more capacity can be trained from where the narrow net got to (the bundled completion).

CPU budget: both nets start with a stride-2 conv 4³ (40³ → 20³), run their U-Net at 20³ / 10³
(/ 5³), and end with a transposed conv back to 40³ joined with the input grid, so the output is
40³ and keeps the input's detail. At full resolution one 8-channel conv 4³ alone costs ~20 ms
on one core of this machine, the whole paper-width net seconds (as the paper reports).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class SameConv3d(nn.Conv3d):
    """A stride-1 Conv3d whose output has its input's size, as ``padding="same"`` gives. An odd
    kernel uses the conv's own padding; an even one is padded here, (k - 1) // 2 before and the
    rest after, as torch would, but without its warning on every call. Same parameters and
    state-dict keys as ``nn.Conv3d``."""

    def __init__(self, c_in: int, c_out: int, kernel: int, bias: bool = True) -> None:
        even = kernel % 2 == 0
        super().__init__(c_in, c_out, kernel, padding=0 if even else kernel // 2, bias=bias)
        # F.pad order: W, H, D; None: nothing to copy (odd kernels, the 1³ bottlenecks)
        self._pad = ((kernel - 1) // 2, kernel // 2) * 3 if even else None

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(F.pad(x, self._pad) if self._pad else x)


def conv_bn(c_in: int, c_out: int, kernel: int) -> nn.Sequential:
    # an even kernel is padded asymmetrically, keeping 40³ → 40³
    return nn.Sequential(SameConv3d(c_in, c_out, kernel, bias=False), nn.BatchNorm3d(c_out))


class BNSC(nn.Module):
    """Bottleneck skip-connection block: conv 4³ → C, 1³ → C/r, conv 4³ → C/r, 1³ → C, BN
    after each (ReLU between), plus the block's input (projected by a 1³ conv when its width
    differs) added to the output."""

    def __init__(self, c_in: int, channels: int, reduction: int = 4, kernel: int = 4) -> None:
        super().__init__()
        narrow = max(1, channels // reduction)
        self.body = nn.ModuleList([conv_bn(c_in, channels, kernel), conv_bn(channels, narrow, 1),
                                   conv_bn(narrow, narrow, kernel), conv_bn(narrow, channels, 1)])
        self.skip = nn.Identity() if c_in == channels else conv_bn(c_in, channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        y = x
        for k, layer in enumerate(self.body):
            y = layer(y)
            if k < len(self.body) - 1:
                y = F.relu(y)
        return F.relu(y + self.skip(x))


@dataclass(frozen=True)
class ShapeNetConfig:
    """``kind``: "completion" (BNSC U-Net) or "areas" (OGAG). ``widths``: channels at the
    full and the half resolution. ``in_channels``: 1 (occupancy) or, for the completion, 2
    (occupancy and the voxels the camera saw through, ``annotator.voxel_grid.seen_free_voxels``).
    ``threshold``: probability above which a voxel counts as occupied / in contact (0.5, the
    reference metric's; the areas net's is chosen on a validation set after training, see
    models.shape_train)."""

    kind: str = "completion"
    widths: tuple[int, int] = (16, 32)
    reduction: int = 4
    kernel: int = 4
    in_channels: int = 1
    grid_size: int = 40
    threshold: float = 0.5

    def to_dict(self) -> dict:
        d = asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ShapeNetConfig":
        d = dict(d)
        d["widths"] = tuple(d.get("widths", cls.widths))
        return cls(**d)


class Head(nn.Module):
    """Back to the full grid: a transposed conv 4³ (stride 2) to a few channels, concatenated
    with the 40³ input so the output keeps the input's fine detail, then conv 4³ → 1 logit."""

    def __init__(self, c_in: int, in_channels: int, kernel: int, fine: int = 4) -> None:
        super().__init__()
        self.up = nn.ConvTranspose3d(c_in, fine, 4, stride=2, padding=1)
        self.out = SameConv3d(fine + in_channels, 1, kernel)

    def forward(self, y: Tensor, x: Tensor) -> Tensor:
        return self.out(torch.cat([F.relu(self.up(y)), x], dim=1))


class ShapeCompletionNet(nn.Module):
    """40³ partial occupancy → 40³ logits of the complete shape. A stride-2 conv 4³ stem takes
    the grid to 20³ (CPU budget); then two BNSC blocks + two max-pools down (20³, 10³), two
    BNSC blocks + two up-samplings up with U-Net skips, and the Head back to 40³."""

    def __init__(self, config: ShapeNetConfig = ShapeNetConfig()) -> None:
        super().__init__()
        c1, c2 = config.widths
        r, k = config.reduction, config.kernel
        self.config = config
        self.stem = nn.Sequential(nn.Conv3d(config.in_channels, c1, 4, stride=2, padding=1,
                                            bias=False), nn.BatchNorm3d(c1), nn.ReLU())
        self.down1 = BNSC(c1, c1, r, k)  # 20³
        self.down2 = BNSC(c1, c2, r, k)  # 10³
        self.up1 = BNSC(c2 + c2, c2, r, k)  # 10³: up-sampled 5³ + skip of down2
        self.up2 = BNSC(c2 + c1, c1, r, k)  # 20³: up-sampled 10³ + skip of down1
        self.head = Head(c1, config.in_channels, k)

    def forward(self, x: Tensor) -> Tensor:
        s1 = self.down1(self.stem(x))
        s2 = self.down2(F.max_pool3d(s1, 2))
        bottom = F.max_pool3d(s2, 2)
        y = self.up1(torch.cat([F.interpolate(bottom, size=s2.shape[2:]), s2], dim=1))
        y = self.up2(torch.cat([F.interpolate(y, size=s1.shape[2:]), s1], dim=1))
        return self.head(y, x)


class GraspAreaNet(nn.Module):
    """40³ (completed) occupancy → 40³ logits of the finger-contact region (OGAG): conv 4³
    stem (stride 2, to 20³), two BNSC, max-pool, two BNSC, up-sample, two BNSC on the
    concatenated skip, and the Head (conv 4³ → 1) back to 40³."""

    def __init__(self, config: ShapeNetConfig = ShapeNetConfig(kind="areas")) -> None:
        super().__init__()
        c1, c2 = config.widths
        r, k = config.reduction, config.kernel
        self.config = config
        self.stem = nn.Sequential(nn.Conv3d(config.in_channels, c1, 4, stride=2, padding=1,
                                            bias=False), nn.BatchNorm3d(c1), nn.ReLU())
        self.down = nn.Sequential(BNSC(c1, c1, r, k), BNSC(c1, c1, r, k))  # 20³
        self.middle = nn.Sequential(BNSC(c1, c2, r, k), BNSC(c2, c2, r, k))  # 10³
        self.up = nn.Sequential(BNSC(c2 + c1, c1, r, k), BNSC(c1, c1, r, k))  # 20³
        self.head = Head(c1, config.in_channels, k)

    def forward(self, x: Tensor) -> Tensor:
        s = self.down(self.stem(x))
        y = self.middle(F.max_pool3d(s, 2))
        y = self.up(torch.cat([F.interpolate(y, size=s.shape[2:]), s], dim=1))
        return self.head(y, x)


def with_seen_free_input(net: nn.Module) -> nn.Module:
    """A copy of a one-channel net that also reads the seen-free channel, answering exactly as
    the original at first: the new channel's weights in the stem and the head start at zero,
    so training from here only adds what that channel tells."""
    if net.config.in_channels != 1:
        raise ValueError(f"expected a one-channel net, got {net.config.in_channels} channels")
    config = replace(net.config, in_channels=2)
    wide = build_shape_net(config)
    state = net.state_dict()
    for name in ("stem.0.weight", "head.out.weight"):
        old = state[name]  # (out, in, k, k, k); the input grid is the last input channel
        new = torch.zeros(old.shape[0], old.shape[1] + 1, *old.shape[2:], dtype=old.dtype)
        new[:, :old.shape[1]] = old
        state[name] = new
    wide.load_state_dict(state)
    return wide.train(net.training)


# The blocks whose input is a concatenation (U-Net skips), per kind: the widths (1st or 2nd)
# of its parts, in order.
_CONCATENATED = {"completion": {"up1": (2, 2), "up2": (2, 1)}, "areas": {"up.0": (2, 1)}}


def widen_shape_net(net: nn.Module, widths: tuple[int, int]) -> nn.Module:
    """A copy of ``net`` with more channels (``widths`` ≥ its own), answering exactly as the
    original at first: each old weight is copied, every new channel gets a fresh initial
    weight for what it reads, and every old channel reads nothing from a new one. Training
    from here adds capacity to a trained net instead of starting a wider one from scratch."""
    old = net.config
    widths = (int(widths[0]), int(widths[1]))
    if widths[0] < old.widths[0] or widths[1] < old.widths[1]:
        raise ValueError(f"cannot narrow a net: widths {old.widths} → {widths}")
    wide = build_shape_net(replace(old, widths=widths))
    state = wide.state_dict()
    size = {1: (old.widths[0], widths[0]), 2: (old.widths[1], widths[1])}
    for name, value in net.state_dict().items():
        if value.shape == state[name].shape:
            state[name] = value.clone()
            continue
        target = state[name].clone()
        if value.dim() <= 1:  # batch norm: new channels keep their fresh statistics
            target[:len(value)] = value
            state[name] = target
            continue
        # conv weights are (out, in, k³); the transposed conv's are (in, out, k³)
        flip = isinstance(_module_of(wide, name), nn.ConvTranspose3d)
        w, v = (target.transpose(0, 1), value.transpose(0, 1)) if flip else (target, value)
        groups = _CONCATENATED[old.kind].get(_block_reading_input(name))
        if groups is None:  # one input group: the old channels come first
            index = torch.arange(v.shape[1])
        else:
            parts, start = [], 0
            for g in groups:
                parts.append(torch.arange(size[g][0]) + start)
                start += size[g][1]
            index = torch.cat(parts)
        rows = torch.zeros((v.shape[0], w.shape[1]) + tuple(w.shape[2:]), dtype=w.dtype)
        rows[:, index] = v
        w[:v.shape[0]] = rows  # writes through the transposed view into target
        state[name] = target
    wide.load_state_dict(state)
    return wide.train(net.training)


def _module_of(net: nn.Module, parameter: str) -> nn.Module:
    return net.get_submodule(parameter.rsplit(".", 1)[0])


def _block_reading_input(parameter: str) -> str | None:
    """The BNSC block whose input ``parameter`` reads (its first conv or its skip), else None."""
    for suffix in (".body.0.0.weight", ".skip.0.weight"):
        if parameter.endswith(suffix):
            return parameter[:-len(suffix)]
    return None


def build_shape_net(config: ShapeNetConfig) -> nn.Module:
    if config.kind == "completion":
        return ShapeCompletionNet(config)
    if config.kind == "areas":
        return GraspAreaNet(config)
    raise ValueError(f"unknown shape network kind {config.kind!r}; one of completion, areas")


def positive_weighted_bce(logits: Tensor, target: Tensor, pos_weight: float,
                          mask: Tensor | None = None) -> Tensor:
    """BCE with positives weighted ``pos_weight`` (occupancy and contacts are sparse; 3D-RecGAN
    weights 0.85 : 0.15, i.e. ≈ 5.7), averaged over the voxels where ``mask`` is 1 (all when
    None: the ignore index of ContactDB's loss)."""
    loss = F.binary_cross_entropy_with_logits(
        logits, target, pos_weight=torch.tensor(pos_weight, dtype=logits.dtype), reduction="none")
    if mask is None:
        return loss.mean()
    return (loss * mask).sum() / mask.sum().clamp(min=1.0)
