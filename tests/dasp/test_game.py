"""The adversarial game's stabilisers: fake pool, R1, instance noise, spectral norm, D's betas,
and the game-health guard, alone and inside the training step."""

import pytest
import torch
from pydantic import ValidationError

from dasp.config import GameConfig, MethodConfig
from dasp.game import FakePool, Game, GameGuard, r1_penalty
from dasp.nets.discriminator import build_discriminator
from dasp.step import build_models, build_optimizers, training_step

H, W = 64, 96


def _cfg(**game):
    cfg = MethodConfig()
    cfg.model.height, cfg.model.width = H, W
    cfg.discriminator.base_channels = 8
    cfg.game = GameConfig(**game)
    return cfg


def _batch(b=2):
    torch.manual_seed(0)
    K = torch.tensor([[0.58 * W, 0, W / 2], [0, 1.92 * H, H / 2], [0, 0, 1]]).expand(b, 3, 3)
    return {"frames": torch.rand(b, 3, 3, H, W), "K": K.clone()}, 5 + torch.rand(b, 3, 1, H, W)


def test_pool_fills_first_then_mixes_history_and_keeps_its_size():
    pool = FakePool(3, torch.Generator().manual_seed(0))
    first = pool.query(torch.arange(3.0).view(3, 1))
    assert first.flatten().tolist() == [0, 1, 2]  # filling: the batch itself
    seen = set()
    for k in range(20):
        out = pool.query(torch.full((2, 1), 10.0 + k))
        assert out.shape == (2, 1) and len(pool.items) == 3
        seen.update(out.flatten().tolist())
    assert {0.0, 1.0, 2.0} & seen, "no stored fake was ever returned"
    assert any(v >= 10 for v in seen)
    assert torch.equal(FakePool(0).query(torch.ones(2, 1)), torch.ones(2, 1))


def test_r1_of_a_linear_critic_is_its_squared_weight_norm():
    w = torch.tensor([3.0, 4.0])
    x = torch.randn(5, 2, requires_grad=True)
    # D(x) = w.x: the gradient is w for every sample, ||w||^2 = 25.
    assert r1_penalty(x @ w, x).item() == pytest.approx(25.0)


def test_guard_engages_on_a_sustained_win_releases_with_hysteresis_and_round_trips():
    guard = GameGuard(gap=0.6, release=0.3, window=3)
    assert [guard.observe(0.9, 0.1) for _ in range(2)] == [None, None]  # window not full yet
    assert guard.observe(0.9, 0.1) == "engaged" and guard.engaged
    assert guard.observe(0.5, 0.1) is None and guard.engaged  # mean 0.67: still winning
    assert guard.observe(0.5, 0.1) is None and guard.engaged  # mean 0.53: between the thresholds
    restored = GameGuard(gap=0.6, release=0.3, window=3)
    restored.load_state_dict(guard.state_dict())
    assert restored.engaged and list(restored.gaps) == list(guard.gaps)
    assert guard.observe(0.1, 0.1) == "released" and not guard.engaged  # mean 0.27 < 0.3
    assert restored.observe(0.1, 0.1) == "released"  # the restored guard decides the same
    assert GameGuard(gap=None, release=0.3, window=1).observe(1.0, 0.0) is None  # off


def test_guard_release_must_sit_below_its_gap():
    with pytest.raises(ValidationError, match="guard_release"):
        GameConfig(guard_gap=0.3, guard_release=0.5)


def test_a_winning_discriminator_is_held_by_the_guard_and_d_stops_moving():
    """A constructed case where D wins: its head's bias is set far from the LSGAN targets so
    that d_real - d_fake is large from the first step (real maps scaled 1, fakes ~0)."""
    cfg = _cfg(guard_gap=0.5, guard_release=0.2, guard_window=2)
    torch.manual_seed(0)
    depth_net, pose_net, disc = build_models(cfg)
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    game = Game(cfg.game)
    batch, prior = _batch()

    class Winning(torch.nn.Module):
        """D that scores the priors 1 and every generated sequence 0: a won game."""

        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, x):
            out = 1e-3 * self.inner(x)  # D's own weights still get (small) gradients
            if x.shape[0] == 2 * batch["frames"].shape[0]:  # the D step: real first, then fake
                out[: x.shape[0] // 2] += 1
            return out

    winning = Winning(disc)
    events, skipped = [], []
    for step in range(4):
        before = [p.detach().clone() for p in disc.parameters()]
        losses = training_step(depth_net, pose_net, winning, opt_g, opt_d, batch, prior, cfg, step=step, game=game)
        moved = any(not torch.equal(a, b) for a, b in zip(before, disc.parameters(), strict=True))
        events.append(game.event)
        skipped.append(losses["d_skipped"])
        assert moved == (losses["d_skipped"] == 0.0)
    assert events[:2] == [None, "engaged"]
    assert skipped == [0.0, 0.0, 1.0, 1.0] and game.guard.skipped == 2
    assert losses["d_gap"] == pytest.approx(1.0, abs=0.01)


def test_stabilisers_change_the_d_step_only_where_switched_on():
    batch, prior = _batch()
    results = {}
    for name, game_cfg in {"plain": {}, "r1": {"r1_gamma": 1.0, "r1_every": 1},
                           "noise": {"instance_noise": 0.5}, "pool": {"fake_pool_size": 4}}.items():
        cfg = _cfg(**game_cfg)
        torch.manual_seed(0)
        depth_net, pose_net, disc = build_models(cfg)
        opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
        game = Game(cfg.game, torch.Generator().manual_seed(0))
        results[name] = training_step(depth_net, pose_net, disc, opt_g, opt_d, batch, prior, cfg, game=game)
    # Same G step without noise (no stabiliser touches it), so the same L_self.
    assert results["r1"]["loss_self"] == results["plain"]["loss_self"] == results["pool"]["loss_self"]
    assert results["r1"]["loss_r1"] > 0 and "loss_r1" not in results["plain"]
    assert results["r1"]["loss_d"] > results["plain"]["loss_d"]  # the penalty is part of L_D
    assert results["noise"]["loss_g"] != results["plain"]["loss_g"]  # noise on what D sees in the G step too
    # The pool is still filling on the first step, so D sees the same fakes.
    assert results["pool"]["loss_d"] == pytest.approx(results["plain"]["loss_d"])


def test_no_game_is_the_plain_step():
    batch, prior = _batch()
    out = []
    for game in (None, True):
        cfg = _cfg()
        torch.manual_seed(0)
        depth_net, pose_net, disc = build_models(cfg)
        opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
        out.append(training_step(depth_net, pose_net, disc, opt_g, opt_d, batch, prior, cfg,
                                 game=Game(cfg.game) if game else None))
    assert {k: out[1][k] for k in out[0]} == out[0]


def test_spectral_norm_bounds_every_layer_and_beta1_d_is_d_only():
    cfg = _cfg()
    cfg.discriminator.spectral_norm = True
    for kind in ("splb", "patch"):
        cfg.discriminator.kind = kind
        disc = build_discriminator(cfg.discriminator)
        layers = [m for m in disc.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
        assert layers and all(torch.nn.utils.parametrize.is_parametrized(m, "weight") for m in layers)
        disc.train()
        for _ in range(30):  # power iterations converge in training mode
            disc(5 + torch.rand(1, 3, 1, H, W))
        for m in layers:
            sigma = torch.linalg.matrix_norm(m.weight.flatten(1), ord=2)
            assert sigma.item() == pytest.approx(1.0, abs=0.05)
    cfg.optim.beta1_d = 0.5
    depth_net, pose_net, disc = build_models(cfg)
    opt_g, opt_d = build_optimizers(depth_net, pose_net, disc, cfg)
    assert opt_g.param_groups[0]["betas"][0] == 0.9 and opt_d.param_groups[0]["betas"] == (0.5, 0.999)
