"""Checkpoints: a full round trip of nets, optimisers, scheduler and RNG; fetching from S3."""

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from dasp.config import GameConfig, MethodConfig
from dasp.game import Game
from dasp.schedule import make_discriminator_scheduler, make_scheduler
from dasp.step import build_models, build_optimizers
from pipeline import checkpoint as ckpt_io
from pipeline import storage


def test_round_trip_restores_everything(tmp_path):
    cfg = MethodConfig()
    cfg.discriminator.base_channels = 8
    torch.manual_seed(0)
    nets = build_models(cfg)
    opt_g, opt_d = build_optimizers(*nets, cfg)
    sched = make_scheduler(opt_g, 10, cfg.optim)
    sched_d = make_discriminator_scheduler(opt_d, 10, cfg.optim)
    for _ in range(7):
        for net in nets:  # real gradients, so that Adam's moments are not empty
            for p in net.parameters():
                p.grad = torch.randn_like(p)
        opt_g.step()
        opt_d.step()
        sched.step()
        sched_d.step()
    game = Game(GameConfig(fake_pool_size=2, guard_gap=0.5, guard_window=2))
    game.pool.query(torch.rand(3, 3, 1, 8, 8))
    game.guard.observe(0.9, 0.1)
    game.guard.observe(0.9, 0.2)
    game.d_steps, game.guard.skipped = 5, 1
    random.seed(3)
    np.random.seed(4)
    torch.manual_seed(5)
    ckpt_io.save(tmp_path, ckpt_io.Parts(*nets, opt_g, opt_d, sched, sched_d, game), step=7,
                 job_config={"stage": "dasp", "method": cfg.model_dump()})
    expected = (random.random(), np.random.rand(), torch.rand(1).item())
    assert not (tmp_path / "checkpoint.pt.partial").exists()

    torch.manual_seed(99)
    fresh = build_models(cfg)
    f_opt_g, f_opt_d = build_optimizers(*fresh, cfg)
    f_sched = make_scheduler(f_opt_g, 10, cfg.optim)
    f_sched_d = make_discriminator_scheduler(f_opt_d, 10, cfg.optim)
    f_game = Game(game.cfg)
    step = ckpt_io.restore(ckpt_io.load(tmp_path),
                           ckpt_io.Parts(*fresh, f_opt_g, f_opt_d, f_sched, f_sched_d, f_game))
    assert step == 7
    assert f_game.guard.engaged and list(f_game.guard.gaps) == pytest.approx([0.8, 0.7])
    assert (f_game.d_steps, f_game.guard.skipped) == (5, 1)
    assert all(torch.equal(a, b) for a, b in zip(f_game.pool.items, game.pool.items, strict=True))
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == expected
    for net, restored in zip(nets, fresh, strict=True):  # depth, pose and D
        for a, b in zip(net.state_dict().values(), restored.state_dict().values(), strict=True):
            assert torch.equal(a, b)
    for opt, restored in ((opt_g, f_opt_g), (opt_d, f_opt_d)):
        saved, loaded = opt.state_dict()["state"], restored.state_dict()["state"]
        assert saved and saved.keys() == loaded.keys()
        for key, moments in saved.items():
            assert moments["exp_avg"].abs().sum() > 0
            assert all(torch.equal(moments[name], loaded[key][name]) for name in ("step", "exp_avg", "exp_avg_sq"))
    assert f_opt_g.param_groups[0]["lr"] == pytest.approx(opt_g.param_groups[0]["lr"])
    assert f_sched.last_epoch == sched.last_epoch
    assert f_sched_d.last_epoch == sched_d.last_epoch == 7
    assert f_opt_d.param_groups[0]["lr"] == pytest.approx(opt_d.param_groups[0]["lr"])

    # A checkpoint for scoring only (a run's best): the same nets and game, no optimiser or
    # schedule state, so a third of the bytes; restoring it leaves a fresh optimiser as it was.
    ckpt_io.save(tmp_path / "best", ckpt_io.Parts(*nets, opt_g, opt_d, sched, sched_d, game), step=7,
                 job_config={"stage": "dasp", "method": cfg.model_dump()}, resumable=False)
    scoring = ckpt_io.load(tmp_path / "best")
    assert [scoring[k] for k in ("opt_g", "opt_d", "scheduler", "scheduler_d")] == [None] * 4
    assert scoring["game"]["d_steps"] == 5 and scoring["step"] == 7
    full_bytes, scoring_bytes = ((p / ckpt_io.FILENAME).stat().st_size for p in (tmp_path, tmp_path / "best"))
    assert scoring_bytes < 0.4 * full_bytes
    unused_opt_g, unused_opt_d = build_optimizers(*fresh, cfg)
    assert ckpt_io.restore(scoring, ckpt_io.Parts(*fresh, unused_opt_g, unused_opt_d), rng=False) == 7
    assert not unused_opt_g.state_dict()["state"]
    for net, restored in zip(nets, fresh, strict=True):
        for a, b in zip(net.state_dict().values(), restored.state_dict().values(), strict=True):
            assert torch.equal(a, b)


def test_not_a_checkpoint_is_refused(tmp_path):
    torch.save({"weights": torch.zeros(1)}, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="not a dasp-checkpoint-v1"):
        ckpt_io.load(tmp_path / "x.pt")


def test_fetch_from_s3_file_and_folder(s3_bucket, random_teacher, tmp_path):
    data = Path(random_teacher).read_bytes()
    storage.atomic_write_bytes(f"{s3_bucket}/runs/day/checkpoint.pt", data)
    local_file = ckpt_io.fetch(f"{s3_bucket}/runs/day/checkpoint.pt", tmp_path / "a")
    assert Path(local_file).read_bytes() == data
    local_dir = ckpt_io.fetch(f"{s3_bucket}/runs/day", tmp_path / "b")
    assert (Path(local_dir) / "checkpoint.pt").read_bytes() == data
    assert ckpt_io.load(local_dir)["step"] == 0
    with pytest.raises(ckpt_io.CheckpointError, match="runs/nothing"):
        ckpt_io.fetch(f"{s3_bucket}/runs/nothing", tmp_path / "c")


def test_fetched_removes_its_copy_of_a_remote_checkpoint_and_passes_a_local_one(s3_bucket, random_teacher):
    storage.atomic_write_bytes(f"{s3_bucket}/runs/kept/checkpoint.pt", Path(random_teacher).read_bytes())
    with ckpt_io.fetched(f"{s3_bucket}/runs/kept/checkpoint.pt") as local:
        assert ckpt_io.load(local)["step"] == 0 and local != random_teacher
    assert not Path(local).exists() and not Path(local).parent.exists()
    with ckpt_io.fetched(random_teacher) as same:
        assert same == random_teacher
    assert Path(random_teacher).exists()  # a local file is the caller's: never removed


def test_an_ema_checkpoint_predicts_with_the_average_and_resumes_the_trained_weights(tmp_path):
    from dasp.inference import DepthPredictor
    from dasp.step import build_ema

    cfg = MethodConfig()
    cfg.model.height, cfg.model.width = 64, 96
    cfg.optim.ema_decay = 0.5
    torch.manual_seed(0)
    depth_net, pose_net, _ = build_models(cfg, with_discriminator=False)
    ema = build_ema(depth_net, cfg)
    for _ in range(3):
        with torch.no_grad():
            for p in depth_net.parameters():
                p.add_(0.1)
        ema.update_parameters(depth_net)
    ckpt_io.save(tmp_path, ckpt_io.Parts(depth_net, pose_net, ema=ema), step=3,
                 job_config={"stage": "day", "method": cfg.model_dump()})
    state = ckpt_io.load(tmp_path)
    name = next(iter(dict(depth_net.named_parameters())))
    # AveragedModel's first update copies w+0.1; then 0.5 (w+0.1) + 0.5 (w+0.2) = w+0.15; then
    # 0.5 (w+0.15) + 0.5 (w+0.3) = w+0.225, which is the trained w+0.3 less 0.075.
    trained = dict(depth_net.named_parameters())[name]
    assert torch.allclose(state["depth_net"][name], trained - 0.075, atol=1e-6)
    assert torch.equal(state["depth_net_train"][name], trained) and state["ema_n_averaged"] == 3

    torch.manual_seed(1)
    fresh, fresh_pose, _ = build_models(cfg, with_discriminator=False)
    fresh_ema = build_ema(fresh, cfg)
    ckpt_io.restore(state, ckpt_io.Parts(fresh, fresh_pose), rng=False)
    ckpt_io.restore_ema(state, fresh_ema)
    assert torch.equal(dict(fresh.named_parameters())[name], trained)
    assert torch.equal(dict(fresh_ema.module.named_parameters())[name], state["depth_net"][name])
    assert int(fresh_ema.n_averaged) == 3
    predictor = DepthPredictor.load(str(tmp_path / ckpt_io.FILENAME), device="cpu")  # the averaged net
    assert torch.equal(dict(predictor.depth_net.named_parameters())[name], state["depth_net"][name])
