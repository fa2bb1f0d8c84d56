"""Depth net, pose net and encoder: shapes, Monodepth2 semantics, local ImageNet weights."""

import pytest
import torch
from torchvision import models

from dasp.config import ModelConfig
from dasp.nets import DepthDecoder, DepthNet, PoseNet, ResnetEncoder

H, W = 64, 96


def test_depth_net_returns_four_sigmoid_disparities_finest_first():
    torch.manual_seed(0)
    net = DepthNet.create(18).eval()
    with torch.no_grad():
        disps = net(torch.rand(2, 3, H, W))
    assert [tuple(d.shape) for d in disps] == [(2, 1, H // 2**s, W // 2**s) for s in range(4)]
    for d in disps:
        assert (d > 0).all() and (d < 1).all()


def test_depth_net_from_config_keeps_training_size():
    net = DepthNet.from_config(ModelConfig(height=64, width=96, num_scales=2))
    assert (net.height, net.width) == (64, 96)
    assert net.decoder.scales == [0, 1]
    assert len(net.decoder.decoder) == 12


def test_resnet50_encoder_channels():
    enc = ResnetEncoder(50)
    assert enc.num_ch_enc == [64, 256, 512, 1024, 2048]
    assert "encoder.layer1.0.conv3.weight" in enc.state_dict()


def test_encoder_rejects_unknown_depth():
    with pytest.raises(ValueError, match="num_layers"):
        ResnetEncoder(34)


def test_encoder_normalises_with_monodepth2_constants():
    # An image equal to the mean 0.45 normalises to zeros, so the first feature is relu(bn(0)).
    enc = ResnetEncoder(18).eval()
    with torch.no_grad():
        f0 = enc(torch.full((1, 3, H, W), 0.45))[0]
        expected = enc.encoder.relu(enc.encoder.bn1(torch.zeros(1, 64, H // 2, W // 2)))
    assert torch.allclose(f0, expected, atol=1e-6)


def test_pose_encoder_imagenet_weights_repeat_and_average_conv1(tmp_path):
    torch.manual_seed(1)
    state = models.resnet18(weights=None).state_dict()
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    depth_enc = ResnetEncoder(18, 1, str(path))
    pose_enc = ResnetEncoder(18, 2, str(path))
    assert torch.equal(depth_enc.encoder.conv1.weight, state["conv1.weight"])
    w = state["conv1.weight"] / 2
    assert torch.allclose(pose_enc.encoder.conv1.weight, torch.cat([w, w], 1))
    assert torch.equal(pose_enc.encoder.layer4[1].conv2.weight, state["layer4.1.conv2.weight"])


def test_imagenet_file_with_wrong_keys_is_refused(tmp_path):
    state = models.resnet18(weights=None).state_dict()
    del state["fc.bias"]
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"bad\.pth.*fc\.bias"):
        ResnetEncoder(18, 1, str(path))


def test_pose_net_output_is_first_frame_scaled_by_a_hundredth():
    # Zero every conv weight but pose2's, so the output is 0.01 * (W3 @ relu(b2) + b3).
    net = PoseNet.create(18).eval()
    dec = net.decoder
    with torch.no_grad():
        for conv in dec.net:
            conv.weight.zero_()
            conv.bias.zero_()
        dec.net[2].bias.fill_(2.0)
        dec.net[3].weight[:, 0, 0, 0] = torch.arange(12.0) * 0.1
        dec.net[3].bias.copy_(torch.arange(12.0))
        axisangle, translation = net(torch.rand(2, 3, H, W), torch.rand(2, 3, H, W))
    j = torch.arange(6.0)
    expected = 0.01 * (0.2 * j + j)
    assert axisangle.shape == (2, 1, 3) and translation.shape == (2, 1, 3)
    assert torch.allclose(axisangle[0, 0], expected[:3])
    assert torch.allclose(translation[1, 0], expected[3:])


def test_decoder_rejects_bad_scales():
    with pytest.raises(ValueError, match="scales"):
        DepthDecoder([64, 64, 128, 256, 512], scales=[4])


def test_imagenet_weights_by_torchvision_name_resolve_without_downloading():
    from dasp.nets.encoder import torchvision_weights

    w = torchvision_weights("IMAGENET1K_V1", 18)
    assert w is models.ResNet18_Weights.IMAGENET1K_V1
    assert torchvision_weights("ResNet50_Weights.IMAGENET1K_V2", 50) is models.ResNet50_Weights.IMAGENET1K_V2
    assert torchvision_weights("DEFAULT", 18) is models.ResNet18_Weights.DEFAULT
    assert w.url.startswith("https://download.pytorch.org/")


def test_wrong_imagenet_weight_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match="IMAGENET1K_V1") as err:
        ResnetEncoder(18, 1, "IMAGENET_V9")
    assert "method.model.imagenet_weights" in str(err.value)


def test_missing_local_weights_file_names_the_setting(tmp_path):
    with pytest.raises(FileNotFoundError, match="method.model.imagenet_weights"):
        ResnetEncoder(18, 1, str(tmp_path / "absent.pth"))


@pytest.fixture
def fresh_url_opener():
    """urllib builds its global opener (with the proxies of that moment) on first use: reset it
    around the test, so the test's proxy applies and no later test inherits it."""
    import urllib.request

    urllib.request.install_opener(None)
    yield
    urllib.request.install_opener(None)


def test_offline_download_error_says_how_to_pass_a_local_file(monkeypatch, tmp_path, fresh_url_opener):
    # An empty torch.hub cache and a proxy that refuses connections: the download really fails,
    # as on a machine without internet.
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    for var in ("https_proxy", "HTTPS_PROXY", "http_proxy", "HTTP_PROXY"):
        monkeypatch.setenv(var, "http://127.0.0.1:9")
    monkeypatch.delenv("no_proxy", raising=False)
    monkeypatch.delenv("NO_PROXY", raising=False)
    with pytest.raises(RuntimeError, match="local path") as err:
        ResnetEncoder(18, 1, "IMAGENET1K_V1")
    assert "method.model.imagenet_weights" in str(err.value) and "resnet18" in str(err.value)
