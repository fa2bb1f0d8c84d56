"""The DASP training step: G and D separation, detached fakes, switches, losses named."""

import pytest
import torch

from dasp.config import MethodConfig
from dasp.step import build_models, build_optimizers, temporal_indices, training_step

H, W = 64, 96


def _cfg(**disc):
    cfg = MethodConfig()
    cfg.model.height, cfg.model.width = H, W
    cfg.discriminator = cfg.discriminator.model_copy(update=disc)
    cfg.discriminator.base_channels = 8
    return cfg


def _batch(b=2, f=3):
    torch.manual_seed(0)
    K = torch.tensor([[0.58 * W, 0, W / 2], [0, 1.92 * H, H / 2], [0, 0, 1]]).expand(b, 3, 3)
    return {"frames": torch.rand(b, f, 3, H, W), "K": K.clone()}


def _snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def _same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=False))


def test_g_step_leaves_d_unchanged_and_d_step_leaves_g_unchanged():
    cfg = _cfg()
    torch.manual_seed(0)
    depth_net, pose_net, disc = build_models(cfg)
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    batch, prior = _batch(), 5 + torch.rand(2, 3, 1, H, W)
    d0, g0 = _snapshot(disc), _snapshot(depth_net)

    # G step only: no D optimiser, so only the generator may move.
    losses = training_step(depth_net, pose_net, disc, opt_g, None, batch, prior, cfg)
    assert _same(d0, _snapshot(disc)), "the G step changed the discriminator"
    assert all(p.grad is None for p in disc.parameters()), "D received gradient from the G step"
    assert not _same(g0, _snapshot(depth_net))
    assert {"loss_self", "loss_g", "loss_photo", "loss_proj", "loss_geom", "loss_smooth"} <= set(losses)

    # D step only: a G optimiser over nothing, so only D may move.
    g1 = _snapshot(depth_net)
    frozen_opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=0.0)
    for p in list(depth_net.parameters()) + list(pose_net.parameters()):
        p.grad = None
    losses = training_step(depth_net, pose_net, disc, frozen_opt, opt_d, batch, prior, cfg)
    assert _same(g1, _snapshot(depth_net)), "the D step changed the generator"
    assert not _same(d0, _snapshot(disc))
    assert {"loss_d", "d_real", "d_fake"} <= set(losses)


def test_no_discriminator_means_self_supervised_only():
    cfg = _cfg(enabled=False)
    depth_net, pose_net, disc = build_models(cfg)
    assert disc is None
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    losses = training_step(depth_net, pose_net, None, opt_g, None, _batch(), None, cfg)
    assert "loss_g" not in losses and "loss_d" not in losses
    assert losses["loss_total_g"] == pytest.approx(losses["loss_self"])


def test_switches_change_parameter_counts_and_terms():
    full = sum(p.numel() for p in build_models(_cfg())[2].parameters())
    stlm = sum(p.numel() for p in build_models(_cfg(use_aslm=False))[2].parameters())
    aslm = sum(p.numel() for p in build_models(_cfg(use_stlm=False))[2].parameters())
    assert len({full, stlm, aslm}) == 3
    cfg = _cfg()
    cfg.loss.use_proj = False
    depth_net, pose_net, disc = build_models(cfg)
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    losses = training_step(depth_net, pose_net, disc, opt_g, opt_d, _batch(), 5 + torch.rand(2, 3, 1, H, W), cfg)
    assert "loss_proj" not in losses


def test_temporal_indices_centre_on_target():
    assert temporal_indices([-1, 0, 1], 1) == [1]
    assert temporal_indices([-1, 0, 1], 2) == [0, 1]
    assert temporal_indices([-1, 0, 1], 3) == [0, 1, 2]
    assert temporal_indices([-2, -1, 0, 1, 2], 3) == [1, 2, 3]
    with pytest.raises(ValueError, match="num_frames=5"):
        temporal_indices([-1, 0, 1], 5)


def test_five_frame_window_with_t5():
    cfg = _cfg(num_frames=5)
    cfg.model.frame_ids = [-2, -1, 0, 1, 2]
    depth_net, pose_net, disc = build_models(cfg)
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    losses = training_step(depth_net, pose_net, disc, opt_g, opt_d, _batch(f=5), 5 + torch.rand(2, 5, 1, H, W), cfg)
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
