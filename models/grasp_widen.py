"""Widen a trained GR-ConvNet to more channels without changing what it computes (Net2WiderNet).

The bundled GR-ConvNet is 16 channels wide (the reference is 32) because training from scratch
on this CPU took hours. Net2WiderNet (Chen, Goodfellow & Shlens, ICLR 2016) starts a wider net
from a narrower one: every new channel copies an old one, and the layer reading it divides the
copied input weights by the number of copies, so the wide net's output is the narrow net's. A
little noise on the copies breaks their symmetry, otherwise they would learn identical weights.

Channel j of a widened layer copies channel ``j mod old``: the old channels keep their places.
(``models.shape_nets.widen_shape_net`` widens the 3D U-Nets another way, with fresh new
channels that the old ones do not read; it is written for their concatenated skip inputs and
3D layers, so it does not apply here.)
"""
from __future__ import annotations

import torch
from torch import Tensor

from .grasp_nets import GRConvNet


def channel_map(old: int, new: int) -> tuple[Tensor, Tensor]:
    """(source channel of each of ``new`` channels, copies of each source's channel)."""
    if new < old:
        raise ValueError(f"channels: a widened net needs at least the old {old}, got {new}")
    source = torch.arange(new) % old
    return source, torch.bincount(source, minlength=old).float()[source]


def _layers(net: GRConvNet) -> list[tuple[str, str, str, bool]]:
    """(parameter prefix, input width, output width, transposed) of every convolution, in
    order; widths are named as in GRConvNet (c, 2c, 4c; "in" and "out" are never widened)."""
    layers = [("encoder.0.0", "in", "c", False), ("encoder.1.0", "c", "2c", False),
              ("encoder.2.0", "2c", "4c", False)]
    for k in range(len(net.residual)):
        layers += [(f"residual.{k}.body.0", "4c", "4c", False),
                   (f"residual.{k}.body.3", "4c", "4c", False)]
    layers += [("decoder.0.0", "4c", "2c", True), ("decoder.1.0", "2c", "c", True),
               ("decoder.2", "c", "c", True), ("heads", "c", "out", False)]
    return layers


def _batch_norm_of(prefix: str) -> str | None:
    """The BatchNorm right after the convolution ``prefix`` (None for the last two layers)."""
    if prefix in ("decoder.2", "heads"):
        return None
    head, last = prefix.rsplit(".", 1)
    return f"{head}.{int(last) + 1}"


def widen_grconvnet(net: GRConvNet, channels: int, noise: float = 0.0, seed: int = 0
                    ) -> GRConvNet:
    """A GR-ConvNet ``channels`` wide computing what ``net`` computes (in train and eval mode;
    exactly with ``noise`` 0). ``noise``: Gaussian noise on the copied channels' weights, as a
    share of each layer's weight spread."""
    old = net.encoder[0][0].out_channels
    in_channels = net.encoder[0][0].in_channels
    wide = GRConvNet(in_channels, channels, net.dropout.p)
    maps = {"in": channel_map(in_channels, in_channels), "out": channel_map(4, 4)}
    for name, factor in (("c", 1), ("2c", 2), ("4c", 4)):
        maps[name] = channel_map(factor * old, factor * channels)
    src, dst = net.state_dict(), wide.state_dict()
    gen = torch.Generator().manual_seed(seed)
    out: dict[str, Tensor] = {}
    for prefix, w_in, w_out, transposed in _layers(net):
        (g_in, n_in), (g_out, _) = maps[w_in], maps[w_out]
        w = src[f"{prefix}.weight"].float()
        if transposed:  # ConvTranspose2d weights are (in, out, k, k)
            w = w[g_in][:, g_out] / n_in.view(-1, 1, 1, 1)
        else:
            w = w[g_out][:, g_in] / n_in.view(1, -1, 1, 1)
        if noise > 0:
            copies = torch.arange(len(g_out)) > g_out.max()  # channels that copy another
            spread = float(w.std()) * noise
            jitter = torch.randn(w.shape, generator=gen) * spread
            mask = copies.view(1, -1, 1, 1) if transposed else copies.view(-1, 1, 1, 1)
            w = w + jitter * mask
        out[f"{prefix}.weight"] = w
        out[f"{prefix}.bias"] = src[f"{prefix}.bias"].float()[g_out]
        bn = _batch_norm_of(prefix)
        if bn is not None:
            for key in ("weight", "bias", "running_mean", "running_var"):
                out[f"{bn}.{key}"] = src[f"{bn}.{key}"].float()[g_out]
            out[f"{bn}.num_batches_tracked"] = src[f"{bn}.num_batches_tracked"]
    missing = set(dst) - set(out)
    if missing:  # a layer this function does not know: fail rather than leave it random
        raise ValueError(f"widen_grconvnet: no rule for {sorted(missing)[:3]}")
    wide.load_state_dict({k: v.to(dst[k].dtype) for k, v in out.items()}, strict=True)
    return wide
