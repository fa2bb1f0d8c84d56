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


def test_depth_is_computed_only_for_frames_a_loss_needs():
    from dasp.config import monodepth2_loss
    from dasp.step import depth_frame_indices

    cfg = MethodConfig()
    cfg.model.frame_ids = [-2, -1, 0, 1, 2]
    assert depth_frame_indices(cfg, adversarial=False) == [0, 1, 2, 3, 4]  # L_geom / L_proj on
    cfg.loss = monodepth2_loss(cfg.loss)
    assert depth_frame_indices(cfg, adversarial=False) == [2]  # the target only
    cfg.discriminator.num_frames = 3
    assert depth_frame_indices(cfg, adversarial=True) == [1, 2, 3]  # D's T frames
    cfg.model.depth_frames = "all"  # the control that gives BatchNorm DASP's batch
    assert depth_frame_indices(cfg, adversarial=False) == [0, 1, 2, 3, 4]


def test_source_frame_ids_hold_l_self_fixed_while_t_grows():
    """Table II: on 5-frame windows L_self warps from [-1, 1] only; D's T frames still get depth."""
    from dasp.step import depth_frame_indices, predict_window, source_indices

    cfg = _cfg(num_frames=5)
    cfg.model.frame_ids = [-2, -1, 0, 1, 2]
    cfg.loss.source_frame_ids = [-1, 1]
    assert source_indices(cfg) == [1, 3]
    assert depth_frame_indices(cfg, adversarial=False) == [1, 2, 3]  # target + L_self's sources
    assert depth_frame_indices(cfg, adversarial=True) == [0, 1, 2, 3, 4]  # + D's 5 frames
    depth_net, pose_net, disc = build_models(cfg)
    batch = _batch(f=5)
    _, poses, sources = predict_window(depth_net, pose_net, batch["frames"], batch["K"], cfg.model.frame_ids,
                                       sources=source_indices(cfg))
    assert sources == [1, 3] and len(poses) == 2
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    losses = training_step(depth_net, pose_net, disc, opt_g, opt_d, batch, 5 + torch.rand(2, 5, 1, H, W), cfg)
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
    with pytest.raises(ValueError, match="source_frame_ids"):
        MethodConfig.model_validate({"model": {"frame_ids": [-1, 0, 1]}, "loss": {"source_frame_ids": [-2, 1]}})


def test_gradient_sizes_compare_l_g_with_l_self_at_the_depth_output():
    from dasp.step import gradient_sizes

    out = torch.tensor([1.0, 2.0, 2.0], requires_grad=True)
    sizes = gradient_sizes((out**2).sum(), 0.5 * out.sum(), out)  # grads 2*out = (2, 4, 4), 0.5 * ones
    assert sizes["grad_self"].item() == pytest.approx(6.0)
    assert sizes["grad_g"].item() == pytest.approx(0.5 * 3**0.5)
    assert sizes["grad_ratio"].item() == pytest.approx(0.5 * 3**0.5 / 6.0)
    cfg = _cfg()
    depth_net, pose_net, disc = build_models(cfg)
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    plain = training_step(depth_net, pose_net, disc, opt_g, opt_d, _batch(), 5 + torch.rand(2, 3, 1, H, W), cfg)
    assert "grad_ratio" not in plain
    measured = training_step(depth_net, pose_net, disc, opt_g, opt_d, _batch(), 5 + torch.rand(2, 3, 1, H, W), cfg,
                             measure_gradients=True)
    assert measured["grad_self"] > 0 and measured["grad_g"] > 0
    assert measured["grad_ratio"] == pytest.approx(measured["grad_g"] / measured["grad_self"], rel=1e-5)


def test_velocity_term_needs_gt_poses_and_is_logged():
    cfg = _cfg()
    cfg.loss.lambda_velocity = 0.1
    torch.manual_seed(0)
    depth_net, pose_net, _ = build_models(cfg, with_discriminator=False)
    opt_g, _ = build_optimizers(depth_net, pose_net, None, cfg)
    batch = _batch()
    with pytest.raises(ValueError, match="lambda_velocity"):
        training_step(depth_net, pose_net, None, opt_g, None, batch, None, cfg)
    pose_gt = torch.eye(4).expand(2, 3, 4, 4).clone()
    pose_gt[:, 0, 2, 3], pose_gt[:, 2, 2, 3] = 0.5, -0.5
    losses = training_step(depth_net, pose_net, None, opt_g, None, batch | {"pose_gt": pose_gt}, None, cfg)
    # The pose net starts near identity, so the term starts near the GT length 0.5.
    assert losses["loss_velocity"] == pytest.approx(0.5, abs=0.05)


def test_init_depth_sets_the_initial_prediction():
    cfg = _cfg()
    cfg.model.init_depth = 10.0
    torch.manual_seed(0)
    depth_net, _, _ = build_models(cfg, with_discriminator=False)
    from dasp.geometry import disp_to_depth

    with torch.no_grad():
        depth = disp_to_depth(depth_net.eval()(torch.rand(2, 3, H, W))[0], 0.1, 100.0)[1]
    assert 3.0 < depth.median().item() < 30.0  # 10 m, give or take the random convs' output
    with pytest.raises(ValueError, match="init_depth"):
        depth_net.decoder.init_depth(500.0, 0.1, 100.0)


@pytest.mark.parametrize("warmup, expected", [(False, [1.0, 1.02, 1.0596]), (True, [1.0, 20 / 11, 5 / 11 + 2.25])])
def test_ema_follows_its_decay_rule(warmup, expected):
    """The first update copies the net (w=1). decay 0.98: without warm-up, 0.98 from then on; with
    it, min(0.98, (1+n)/(10+n)) after n averaged updates: 2/11, then 3/12, so the average follows
    a young run's weights (w=2, 3) closely."""
    from dasp.step import build_ema

    cfg = MethodConfig()
    cfg.optim.ema_decay, cfg.optim.ema_warmup = 0.98, warmup
    net = torch.nn.Linear(1, 1, bias=False)
    ema = build_ema(net, cfg)
    for step, want in enumerate(expected, start=1):
        with torch.no_grad():
            net.weight.fill_(float(step))
        ema.update_parameters(net)
        assert ema.module.weight.item() == pytest.approx(want, rel=1e-5)
