"""DepthPredictor from checkpoints and Monodepth2 folders, and ONNX export parity."""

import pytest
import torch

from dasp.config import MethodConfig, ModelConfig
from dasp.geometry import disp_to_depth
from dasp.inference import DepthPredictor, export_onnx, onnx_parity
from dasp.monodepth2 import save_monodepth2
from dasp.nets import DepthNet, PoseNet

H, W = 64, 96


def _checkpoint(tmp_path, **extra):
    torch.manual_seed(0)
    cfg = MethodConfig(model=ModelConfig(height=H, width=W, min_depth=0.5, max_depth=50.0))
    net = DepthNet.from_config(cfg.model)
    path = tmp_path / "ckpt.pt"
    torch.save(
        {
            "format": "dasp-checkpoint-v1",
            "method_config": cfg.model_dump(),
            "depth_net": net.state_dict(),
            "step": 7,
            **extra,
        },
        path,
    )
    return net.eval(), path


def test_predictor_from_checkpoint_matches_the_depth_net(tmp_path):
    net, path = _checkpoint(tmp_path)
    predictor = DepthPredictor.from_checkpoint(str(path), device="cpu")
    images = torch.rand(2, 3, H, W)
    depth, disp = predictor(images)
    with torch.no_grad():
        expected_disp, expected_depth = disp_to_depth(net(images)[0], 0.5, 50.0)
    assert depth.shape == (2, 1, H, W)
    assert torch.allclose(disp, expected_disp, atol=1e-6)
    assert torch.allclose(depth, expected_depth, atol=1e-4)
    assert ((depth >= 0.5) & (depth <= 50.0)).all()


def test_predictor_runs_at_training_size_and_returns_input_size(tmp_path):
    _, path = _checkpoint(tmp_path)
    predictor = DepthPredictor.from_checkpoint(str(path), device="cpu")
    depth, disp = predictor(torch.rand(1, 3, 100, 150))
    assert depth.shape == disp.shape == (1, 1, 100, 150)
    model_depth, _ = predictor(torch.rand(1, 3, 100, 150), at_input_size=False)
    assert model_depth.shape == (1, 1, H, W)


def test_checkpoint_of_another_format_is_refused(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, path)
    with pytest.raises(ValueError, match="dasp-checkpoint-v1"):
        DepthPredictor.from_checkpoint(str(path))


def test_checkpoint_with_wrong_keys_names_them(tmp_path):
    net, path = _checkpoint(tmp_path)
    ckpt = torch.load(path, weights_only=True)
    ckpt["depth_net"].pop("decoder.decoder.0.conv.conv.bias")
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="decoder.decoder.0.conv.conv.bias"):
        DepthPredictor.from_checkpoint(str(path))


def test_predictor_from_monodepth2_and_from_depth_net(tmp_path):
    torch.manual_seed(1)
    net, pose = DepthNet.create(18), PoseNet.create(18)
    save_monodepth2(str(tmp_path), net, pose, H, W)
    predictor = DepthPredictor.from_monodepth2(str(tmp_path), device="cpu")
    assert (predictor.height, predictor.width) == (H, W)
    images = torch.rand(1, 3, H, W)
    depth, _ = predictor(images)
    direct, _ = DepthPredictor.from_depth_net(net, 0.1, 100.0, device="cpu")(images)
    assert torch.allclose(depth, direct, atol=1e-4)


def test_size_not_divisible_by_32_without_a_training_size_is_refused():
    predictor = DepthPredictor.from_depth_net(DepthNet.create(18), 0.1, 100.0, device="cpu")
    with pytest.raises(ValueError, match="divisible by 32"):
        predictor(torch.rand(1, 3, 50, 96))


def test_onnx_export_parity(tmp_path):
    torch.manual_seed(2)
    net = DepthNet.create(18).eval()
    path = export_onnx(net, str(tmp_path / "depth.onnx"), H, W)
    diff = onnx_parity(net, path, torch.rand(2, 3, H, W))
    assert diff < 1e-4
