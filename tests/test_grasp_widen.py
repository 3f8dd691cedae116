"""Widening a trained GR-ConvNet (Net2WiderNet): the wide net computes what the narrow one did."""
import pytest
import torch

from models.grasp_nets import GRConvNet
from models.grasp_widen import channel_map, widen_grconvnet

torch.set_num_threads(1)


def _trained_looking(channels: int) -> GRConvNet:
    """A GR-ConvNet whose BatchNorms carry non-trivial statistics and affine terms, as a
    trained one does (fresh ones are the identity, which would hide a mapping error)."""
    torch.manual_seed(0)
    net = GRConvNet(4, channels, dropout=0.0)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.normal_()
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.normal_()
            m.bias.data.normal_()
    return net


def test_channel_map_keeps_the_old_channels_in_place():
    source, copies = channel_map(3, 7)
    assert source.tolist() == [0, 1, 2, 0, 1, 2, 0]
    assert copies.tolist() == [3, 2, 2, 3, 2, 2, 3]  # channel 0 now appears three times
    with pytest.raises(ValueError, match="at least the old 3"):
        channel_map(3, 2)


@pytest.mark.parametrize("channels", [8, 12])  # twice as wide, and a width that is no multiple
def test_widened_net_computes_the_same_maps(channels):
    narrow = _trained_looking(4)
    wide = widen_grconvnet(narrow, channels)
    assert wide.encoder[0][0].out_channels == channels
    assert wide.residual[0].body[0].in_channels == 4 * channels
    x = torch.randn(2, 4, 40, 40)
    for mode in ("eval", "train"):  # running statistics, and the batch's own
        getattr(narrow, mode)(), getattr(wide, mode)()
        with torch.no_grad():
            torch.testing.assert_close(wide(x), narrow(x), atol=1e-5, rtol=1e-4)


def test_noise_breaks_the_copies_symmetry_but_keeps_the_maps_close():
    narrow = _trained_looking(4).eval()
    wide = widen_grconvnet(narrow, 8, noise=0.01, seed=1).eval()
    w = wide.encoder[1][0].weight
    assert not torch.equal(w[:8], w[8:])  # copied output channels no longer identical
    assert torch.equal(w[:8, :4] * 2, narrow.encoder[1][0].weight)  # the originals untouched
    x = torch.randn(1, 4, 40, 40)
    with torch.no_grad():
        gap = (wide(x) - narrow(x)).abs().max()
    assert 0 < gap < 0.05


def test_fine_tuning_a_narrow_init_at_a_larger_width(tmp_path, capsys):
    from app.cli import main
    from models.grasp_predict import load_grasp_net
    from models.grasp_train import train_grasps
    from tests.grasp_scenes import make_grasp_scene

    scenes = tmp_path / "scenes"
    make_grasp_scene(scenes, 3, "a")
    base = tmp_path / "base.pt"
    train_grasps(scenes, base, arch="grconvnet", channels=4, epochs=1, input_size=48)
    wide_out = tmp_path / "wide.pt"
    assert main(["train", "grasps", "--data", str(scenes), "--out", str(wide_out), "--init",
                 str(base), "--channels", "8", "--epochs", "1", "--lr", "0"]) == 0
    narrow, cn, _ = load_grasp_net(base)
    wide, cw, meta = load_grasp_net(wide_out)
    assert cn.channels == 4 and cw.channels == 8 and cw.input_size == 48
    assert meta["init"] == str(base)
    x = torch.randn(1, 4, 48, 48)
    with torch.no_grad():  # lr 0: only BatchNorm's running statistics moved, and the noise
        gap = (wide(x) - narrow(x)).abs().max()
    assert gap < 0.1 * narrow(x).abs().max()
    # narrowing, or widening a GG-CNN, is refused before any data is read
    with pytest.raises(ValueError, match="can only be widened"):
        train_grasps(scenes, tmp_path / "x.pt", epochs=1, init=wide_out, channels=4)
    gg = tmp_path / "gg.pt"
    train_grasps(scenes, gg, arch="ggcnn", epochs=1, input_size=48)
    capsys.readouterr()
    assert main(["train", "grasps", "--data", str(scenes), "--out", str(tmp_path / "y.pt"),
                 "--init", str(gg), "--channels", "32", "--epochs", "1"]) == 1
    err = capsys.readouterr().err
    assert "only a GR-ConvNet" in err and str(gg) in err and "Traceback" not in err
    assert not (tmp_path / "y.pt").exists()

