"""L_self terms, LSGAN losses and the schedule: known values and invariants."""

import math

import pytest
import torch

from dasp import geometry
from dasp.config import LossConfig, OptimConfig
from dasp.losses import (
    GeometricConsistency,
    ProjectionConsistencyLoss,
    SelfSupervisedLoss,
    SmoothnessLoss,
    ViewInputs,
    lsgan_d_loss,
    lsgan_g_loss,
)
from dasp.schedule import lr_at, make_discriminator_scheduler, make_scheduler

H, W = 24, 32


def _K(b=1):
    K = torch.tensor([[20.0, 0, W / 2], [0, 20.0, H / 2], [0, 0, 1]])
    return geometry.K_to_4x4(K.expand(b, 3, 3).clone())


def _two_views(depth_value=None, shift=0.5):
    """A scene (random-depth surface), its depth, and a pure forward/sideways translation."""
    torch.manual_seed(0)
    b = 2
    depth_t = depth_value if depth_value is not None else 5 + torch.rand(b, 1, H, W)
    T = torch.eye(4).expand(b, 4, 4).clone()
    T[:, 0, 3] = shift  # camera moved sideways: target -> source
    K = _K(b)
    return depth_t, T, K


def test_projection_loss_zero_for_consistent_views_and_grows_with_perturbation():
    depth_t, T, K = _two_views()
    inv_K = torch.linalg.inv(K)
    # Source depth that is exactly consistent: render the target surface into the source view
    # by a constant-depth plane (translation along x keeps z), so D_s = D_t->s everywhere.
    plane = torch.full_like(depth_t, 6.0)
    img = torch.rand(2, 3, H, W)
    warped = geometry.warp(img, plane, plane, K, inv_K, T)
    loss = ProjectionConsistencyLoss(normalize=False)
    ok = loss(warped.points_src_cam, warped.points_tgt_in_src, warped.valid_mask, plane)
    assert ok.item() < 1e-4
    bumped = plane * (1 + 0.2 * torch.rand_like(plane))
    warped_bad = geometry.warp(img, bumped, plane, K, inv_K, T)
    bad = loss(warped_bad.points_src_cam, warped_bad.points_tgt_in_src, warped_bad.valid_mask, plane)
    assert bad.item() > 0.1
    # The normalised form is invariant to a joint scale of depth and translation.
    norm = ProjectionConsistencyLoss(normalize=True)
    T2 = T.clone()
    T2[:, :3, 3] *= 3
    w1 = geometry.warp(img, bumped, plane, K, inv_K, T)
    w3 = geometry.warp(img, bumped * 3, plane * 3, K, inv_K, T2)
    a = norm(w1.points_src_cam, w1.points_tgt_in_src, w1.valid_mask, plane)
    c = norm(w3.points_src_cam, w3.points_tgt_in_src, w3.valid_mask, plane * 3)
    assert a.item() == pytest.approx(c.item(), rel=1e-4)


def test_depth_difference_in_unit_interval_and_zero_when_equal():
    g = GeometricConsistency()
    a = torch.rand(1000) * 50 + 1e-3
    b = torch.rand(1000) * 50 + 1e-3
    d = g(a, b)
    assert d.min() >= 0 and d.max() <= 1
    assert g(a, a).abs().max() < 1e-6
    assert g(torch.tensor([1.0]), torch.tensor([3.0])).item() == pytest.approx(0.5)


def test_smoothness_zero_for_constant_disparity_and_scale_invariant():
    s = SmoothnessLoss()
    img = torch.rand(1, 3, H, W)
    assert s(torch.full((1, 1, H, W), 0.3), img).item() == pytest.approx(0.0, abs=1e-7)
    disp = torch.rand(1, 1, H, W)
    assert s(disp, img).item() == pytest.approx(s(disp * 7, img).item(), rel=1e-5)


def test_lsgan_known_values():
    ones, zeros = torch.ones(4), torch.zeros(4)
    assert lsgan_d_loss(ones, zeros).item() == 0.0
    assert lsgan_d_loss(zeros, ones).item() == pytest.approx(1.0)
    assert lsgan_g_loss(ones).item() == 0.0
    assert lsgan_g_loss(zeros).item() == pytest.approx(0.5)


def _disp_for_depth(depth, min_depth=0.1, max_depth=100.0):
    """The sigmoid output that disp_to_depth maps to ``depth``."""
    min_disp, max_disp = 1 / max_depth, 1 / min_depth
    return (1 / depth - min_disp) / (max_disp - min_disp)


def _views(cfg_depth=6.0):
    depth_t, T, K = _two_views()
    inv_K = torch.linalg.inv(K)
    img_s = torch.rand(2, 3, H, W)
    plane = torch.full((2, 1, H, W), cfg_depth)
    target = geometry.warp(img_s, plane, plane, K, inv_K, T).image
    disps = [_disp_for_depth(plane)] * 2
    return ViewInputs(target=target, sources=[img_s], target_disps=disps, source_disps=[disps],
                      poses=[T], K=K, inv_K=inv_K)


def test_self_loss_switches_change_terms_and_total():
    views = _views()
    full = SelfSupervisedLoss(LossConfig(), min_depth=0.1, max_depth=100)(views)
    assert {"loss_photo", "loss_smooth", "loss_geom", "loss_proj"} <= set(full)
    off = SelfSupervisedLoss(LossConfig(use_proj=False, use_geom=False), 0.1, 100)(views)
    assert "loss_proj" not in off and "loss_geom" not in off
    expected = 0.7 * off["loss_photo"] + 0.1 * off["loss_smooth"]
    assert off["loss_self"].item() == pytest.approx(expected.item(), rel=1e-5)
    lam = LossConfig(lambda_photo=0.0, lambda_smooth=0.0, lambda_geom=0.0, lambda_proj=2.0)
    only_proj = SelfSupervisedLoss(lam, 0.1, 100)(views)
    assert only_proj["loss_self"].item() == pytest.approx(2.0 * only_proj["loss_proj"].item(), rel=1e-5)


def test_photometric_term_small_for_correct_geometry_and_larger_for_wrong():
    views = _views()
    fn = SelfSupervisedLoss(LossConfig(use_automask=False), 0.1, 100)
    right = fn(views)["loss_photo"].item()
    wrong = _views()
    wrong.target_disps = [_disp_for_depth(torch.full((2, 1, H, W), 2.0))] * 2
    bad = fn(wrong)["loss_photo"].item()
    assert right < 0.5 * bad


def test_schedule_warmup_then_step_decay():
    cfg = OptimConfig()
    spe = 100
    assert lr_at(0, spe, cfg) == pytest.approx(3e-5)
    assert lr_at(250, spe, cfg) == pytest.approx(3e-5 + 0.5 * 7e-5)
    assert lr_at(500, spe, cfg) == pytest.approx(1e-4)
    assert lr_at(15 * spe - 1, spe, cfg) == pytest.approx(1e-4)
    assert lr_at(15 * spe, spe, cfg) == pytest.approx(5e-5)
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([p], lr=1.0)
    sched = make_scheduler(opt, spe, cfg)
    seen = []
    for _ in range(600):
        seen.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert seen[0] == pytest.approx(3e-5) and seen[500] == pytest.approx(1e-4)
    assert all(a <= b + 1e-12 for a, b in zip(seen[:500], seen[1:501], strict=False))
    assert not math.isnan(seen[-1])


def test_discriminator_follows_the_generator_schedule_at_its_own_peak():
    cfg = OptimConfig(lr_d=2e-4, warmup_steps=10, decay_epochs=[1])
    spe = 20
    p, q = torch.nn.Parameter(torch.zeros(1)), torch.nn.Parameter(torch.zeros(1))
    opt_g, opt_d = torch.optim.Adam([p], lr=1.0), torch.optim.Adam([q], lr=1.0)
    sched_g, sched_d = make_scheduler(opt_g, spe, cfg), make_discriminator_scheduler(opt_d, spe, cfg)
    for step in range(30):
        lr_g, lr_d = opt_g.param_groups[0]["lr"], opt_d.param_groups[0]["lr"]
        assert lr_g == pytest.approx(lr_at(step, spe, cfg))
        assert lr_d == pytest.approx(2e-4 * lr_at(step, spe, cfg) / 1e-4)  # same shape, D's peak
        opt_g.step(), opt_d.step(), sched_g.step(), sched_d.step()
    assert opt_d.param_groups[0]["lr"] == pytest.approx(1e-4)  # halved at epoch 1 (step 20)
    constant = OptimConfig(lr_d_schedule="constant")
    assert make_discriminator_scheduler(opt_d, spe, constant) is None
    assert make_discriminator_scheduler(None, spe, cfg) is None


def test_consistency_warmup_ramps_geom_and_proj_in():
    views = _views()
    views.source_disps = [[_disp_for_depth(torch.full((2, 1, H, W), 7.0))] * 2]  # inconsistent
    fn = SelfSupervisedLoss(LossConfig(consistency_warmup_steps=100), 0.1, 100)
    at0 = fn(views, step=0)
    assert at0["loss_geom"].item() > 0 and at0["loss_proj"].item() > 0
    base = 0.7 * at0["loss_photo"] + 0.1 * at0["loss_smooth"]
    assert at0["loss_self"].item() == pytest.approx(base.item(), rel=1e-5)
    half = fn(views, step=50)
    expected = 0.7 * half["loss_photo"] + 0.1 * half["loss_smooth"] + 0.5 * 0.5 * (half["loss_geom"] + half["loss_proj"])
    assert half["loss_self"].item() == pytest.approx(expected.item(), rel=1e-5)
    assert fn.consistency_scale(500) == 1.0 and fn.consistency_scale(None) == 1.0


def _pose(tx, tz, yaw=0.0):
    rot = geometry.rot_from_axisangle(torch.tensor([[0.0, yaw, 0.0]]))
    rot[:, :3, 3] = torch.tensor([tx, 0.0, tz])
    return rot


def test_velocity_loss_is_zero_for_the_gt_translation_and_grows_with_a_wrong_one():
    from dasp.losses import VelocityLoss

    gt = [_pose(0.1, -0.56, 0.01), _pose(-0.1, 0.56, -0.01)]
    for target in ("norm", "vector"):
        loss = VelocityLoss(target)
        assert loss(gt, gt).item() == pytest.approx(0.0, abs=1e-7)
        short = [_pose(0.05, -0.28, 0.01), _pose(-0.05, 0.28, -0.01)]  # half the length
        longer = [_pose(0.3, -1.68, 0.01), _pose(-0.3, 1.68, -0.01)]  # three times
        assert 0 < loss(short, gt).item() < loss(longer, gt).item()
        assert loss(short, gt).item() == pytest.approx(0.5 * math.hypot(0.1, 0.56), rel=1e-4)
    # The norm ignores the direction; the vector does not.
    reversed_ = [_pose(-0.1, 0.56, 0.01), _pose(0.1, -0.56, -0.01)]
    assert VelocityLoss("norm")(reversed_, gt).item() == pytest.approx(0.0, abs=1e-6)
    assert VelocityLoss("vector")(reversed_, gt).item() == pytest.approx(2 * math.hypot(0.1, 0.56), rel=1e-4)
    with pytest.raises(ValueError, match="norm"):
        VelocityLoss("speed")


def test_monodepth2_loss_without_source_depths_equals_the_loss_with_them():
    from dasp.config import monodepth2_loss

    cfg = monodepth2_loss(LossConfig())
    assert (cfg.lambda_photo, cfg.lambda_smooth, cfg.use_geom, cfg.use_proj) == (1.0, 1e-3, False, False)
    views = _views()
    torch.manual_seed(0)
    full = SelfSupervisedLoss(cfg)(views)
    views.source_disps = None  # what the step passes when no loss needs source depth
    torch.manual_seed(0)
    target_only = SelfSupervisedLoss(cfg)(views)
    assert set(full) == set(target_only) == {"loss_self", "loss_photo", "loss_smooth"}
    for k in full:
        assert torch.allclose(full[k], target_only[k])


def test_proj_trains_pose_false_stops_l_proj_at_the_pose_only():
    """Same L_proj value; its gradient reaches the depths either way, the pose only by default."""
    def grads(trains_pose: bool):
        views = _views()
        pose = views.poses[0].clone().requires_grad_(True)
        disp_t = views.target_disps[0].clone().requires_grad_(True)
        disp_s = disp_t.detach().clone().mul(1.1).requires_grad_(True)  # an inconsistent source depth
        views.poses, views.target_disps, views.source_disps = [pose], [disp_t], [[disp_s]]
        cfg = LossConfig(lambda_photo=0.0, lambda_smooth=0.0, use_geom=False, proj_normalize=False,
                         proj_trains_pose=trains_pose)
        out = SelfSupervisedLoss(cfg, 0.1, 100)(views)
        out["loss_self"].backward()
        return out["loss_proj"].item(), pose.grad, disp_t.grad, disp_s.grad

    value, pose_grad, t_grad, s_grad = grads(True)
    value_fixed, pose_grad_fixed, t_grad_fixed, s_grad_fixed = grads(False)
    assert value > 0 and value_fixed == pytest.approx(value, rel=1e-6)
    assert pose_grad is not None and pose_grad.abs().sum() > 0
    assert pose_grad_fixed is None or pose_grad_fixed.abs().sum() == 0
    assert t_grad_fixed.abs().sum() > 0 and s_grad_fixed.abs().sum() > 0


def test_self_discovered_mask_is_one_minus_d_diff_and_detached():
    from dasp.losses import GeometricConsistency

    computed = torch.tensor([2.0, 3.0, 1.0], requires_grad=True)
    sampled = torch.tensor([2.0, 1.0, 1e9])
    diff = GeometricConsistency()(computed, sampled)
    mask = GeometricConsistency.self_discovered_mask(diff)
    assert torch.allclose(mask, torch.tensor([1.0, 0.5, 0.0]), atol=1e-6) and not mask.requires_grad
