"""Loading and writing Monodepth2 release files.

The fixture files are written here from Monodepth2's own layout (key names and shapes
spelled out below, not taken from our modules), so a drift in our naming fails the tests.
"""

import math

import pytest
import torch
from torchvision import models

from dasp.monodepth2 import load_monodepth2, save_monodepth2
from dasp.torch_file import CheckpointError, check_state_dict

H, W = 64, 96
ENC = [64, 64, 128, 256, 512]  # ResNet-18 num_ch_enc
DEC = [16, 32, 64, 128, 256]  # Monodepth2 num_ch_dec


def _m2_encoder_state(num_input_images=1):
    """Monodepth2's ResnetEncoder holds a torchvision ResNet as ``encoder``."""
    state = {f"encoder.{k}": v for k, v in models.resnet18(weights=None).state_dict().items()}
    if num_input_images > 1:
        state["encoder.conv1.weight"] = torch.randn(64, 3 * num_input_images, 7, 7) * 0.01
    return state


def _m2_decoder_shapes():
    """Monodepth2's OrderedDict order: for i = 4..0 upconv(i,0), upconv(i,1); then dispconv 0..3."""
    shapes = {}
    n = 0
    for i in range(4, -1, -1):
        ch_in = ENC[-1] if i == 4 else DEC[i + 1]
        shapes[f"decoder.{n}.conv.conv.weight"] = (DEC[i], ch_in, 3, 3)
        shapes[f"decoder.{n}.conv.conv.bias"] = (DEC[i],)
        n += 1
        ch_in = DEC[i] + (ENC[i - 1] if i > 0 else 0)
        shapes[f"decoder.{n}.conv.conv.weight"] = (DEC[i], ch_in, 3, 3)
        shapes[f"decoder.{n}.conv.conv.bias"] = (DEC[i],)
        n += 1
    for s in range(4):
        shapes[f"decoder.{n}.conv.weight"] = (1, DEC[s], 3, 3)
        shapes[f"decoder.{n}.conv.bias"] = (1,)
        n += 1
    return shapes


def _m2_pose_shapes():
    return {
        "net.0.weight": (256, 512, 1, 1),
        "net.0.bias": (256,),
        "net.1.weight": (256, 256, 3, 3),
        "net.1.bias": (256,),
        "net.2.weight": (256, 256, 3, 3),
        "net.2.bias": (256,),
        "net.3.weight": (12, 256, 1, 1),
        "net.3.bias": (12,),
    }


def _write_folder(folder, decoder_state=None, encoder_state=None):
    torch.manual_seed(0)
    enc = encoder_state if encoder_state is not None else _m2_encoder_state()
    enc = dict(enc, height=H, width=W, use_stereo=False)
    dec = decoder_state or {k: torch.randn(s) * 0.05 for k, s in _m2_decoder_shapes().items()}
    torch.save(enc, folder / "encoder.pth")
    torch.save(dec, folder / "depth.pth")
    torch.save(_m2_encoder_state(2), folder / "pose_encoder.pth")
    torch.save(
        {k: torch.randn(s) * 0.05 for k, s in _m2_pose_shapes().items()}, folder / "pose.pth"
    )
    return enc, dec


def test_monodepth2_files_load_with_every_key(tmp_path):
    enc, dec = _write_folder(tmp_path)
    depth_net, pose_net = load_monodepth2(str(tmp_path))
    assert (depth_net.height, depth_net.width) == (H, W)
    enc_loaded = depth_net.encoder.state_dict()
    assert set(enc_loaded) == set(enc) - {"height", "width", "use_stereo"}
    assert torch.equal(
        enc_loaded["encoder.layer3.1.bn2.running_var"], enc["encoder.layer3.1.bn2.running_var"]
    )
    dec_loaded = depth_net.decoder.state_dict()
    assert set(dec_loaded) == set(dec)
    assert all(torch.equal(dec_loaded[k], dec[k]) for k in dec)
    assert set(pose_net.decoder.state_dict()) == set(_m2_pose_shapes())
    assert pose_net.encoder.encoder.conv1.weight.shape == (64, 6, 7, 7)
    assert not depth_net.training and not pose_net.training


def test_decoder_applies_modules_in_monodepth2_order(tmp_path):
    """Hand-computed case. All weights zero except the centre tap from input channel 0 to
    output channel 0 of every conv, so channel 0 carries one value down the chain:
    v <- elu(v + b_k) through decoder.0 .. decoder.9 in Monodepth2's order, and scale s
    reads sigmoid(v + d_s) after upconv(s, 1) = decoder.(2 * (4 - s) + 1) via decoder.(10 + s).
    ELU is nonlinear for negative inputs, so another order gives other numbers.
    """
    biases = [0.5, -1.2, 0.3, -0.7, 1.1, -2.0, 0.4, -0.3, -1.5, 0.9]
    disp_biases = [0.1, -0.4, 0.7, -1.0]
    state = {}
    for k, shape in _m2_decoder_shapes().items():
        t = torch.zeros(shape)
        if k.endswith("weight"):
            t[0, 0, 1, 1] = 1.0
        else:
            n = int(k.split(".")[1])
            t[0] = biases[n] if n < 10 else disp_biases[n - 10]
        state[k] = t
    _write_folder(tmp_path, decoder_state=state)
    depth_net, _ = load_monodepth2(str(tmp_path))

    f_in = 0.25  # channel 0 of the coarsest feature map
    features = [torch.zeros(1, c, H // 2 ** (i + 1), W // 2 ** (i + 1)) for i, c in enumerate(ENC)]
    features[-1][:, 0] = f_in
    with torch.no_grad():
        disps = depth_net.decoder(features)

    def elu(x):
        return x if x > 0 else math.exp(x) - 1

    values, v = [], f_in
    for b in biases:
        v = elu(v + b)
        values.append(v)
    for s in range(4):
        expected = 1 / (1 + math.exp(-(values[2 * (4 - s) + 1] + disp_biases[s])))
        assert disps[s].shape == (1, 1, H // 2**s, W // 2**s)
        assert torch.allclose(disps[s], torch.full_like(disps[s], expected), atol=1e-6), s


def test_missing_and_unexpected_keys_are_named_with_the_file(tmp_path):
    dec = {k: torch.zeros(s) for k, s in _m2_decoder_shapes().items()}
    del dec["decoder.13.conv.bias"]
    dec["decoder.14.conv.weight"] = torch.zeros(1)
    _write_folder(tmp_path, decoder_state=dec)
    with pytest.raises(ValueError, match=r"depth\.pth") as err:
        load_monodepth2(str(tmp_path))
    assert "decoder.13.conv.bias" in str(err.value) and "decoder.14.conv.weight" in str(err.value)


def test_wrong_shape_is_refused(tmp_path):
    enc = _m2_encoder_state()
    enc["encoder.fc.weight"] = torch.zeros(10, 512)
    _write_folder(tmp_path, encoder_state=enc)
    with pytest.raises(ValueError, match=r"encoder\.pth.*encoder\.fc\.weight"):
        load_monodepth2(str(tmp_path))


def test_files_without_num_batches_tracked_load(tmp_path):
    enc = {k: v for k, v in _m2_encoder_state().items() if not k.endswith("num_batches_tracked")}
    _write_folder(tmp_path, encoder_state=enc)
    depth_net, _ = load_monodepth2(str(tmp_path))
    assert depth_net.encoder.encoder.bn1.num_batches_tracked == 0


def test_missing_file_is_named(tmp_path):
    _write_folder(tmp_path)
    (tmp_path / "pose.pth").unlink()
    with pytest.raises(CheckpointError, match=r"pose\.pth"):
        load_monodepth2(str(tmp_path))


def test_save_then_load_round_trip(tmp_path):
    _write_folder(tmp_path)
    depth_net, pose_net = load_monodepth2(str(tmp_path))
    out = tmp_path / "saved"
    save_monodepth2(str(out), depth_net, pose_net, 128, 192)
    enc = torch.load(out / "encoder.pth", weights_only=True)
    assert (enc["height"], enc["width"], enc["use_stereo"]) == (128, 192, False)
    depth2, pose2 = load_monodepth2(str(out))
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        assert torch.equal(depth_net(x)[0], depth2(x)[0])
        assert torch.equal(pose_net(x, x)[1], pose2(x, x)[1])
    assert (depth2.height, depth2.width) == (128, 192)


def test_check_state_dict_accepts_an_exact_match():
    module = torch.nn.Linear(2, 3)
    check_state_dict(module, module.state_dict(), "linear")
    with pytest.raises(ValueError, match="teacher.pth.*missing keys.*bias"):
        check_state_dict(module, {"weight": torch.zeros(3, 2)}, "teacher.pth")
