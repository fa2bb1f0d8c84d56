"""Checkpoints: a full round trip of nets, optimisers, scheduler and RNG; fetching from S3."""

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from dasp.config import MethodConfig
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
        opt_g.step()
        opt_d.step()
        sched.step()
        sched_d.step()
    random.seed(3)
    np.random.seed(4)
    torch.manual_seed(5)
    ckpt_io.save(tmp_path, step=7, job_config={"stage": "dasp", "method": cfg.model_dump()}, depth_net=nets[0],
                 pose_net=nets[1], discriminator=nets[2], opt_g=opt_g, opt_d=opt_d, scheduler=sched, scheduler_d=sched_d)
    expected = (random.random(), np.random.rand(), torch.rand(1).item())
    assert not (tmp_path / "checkpoint.pt.partial").exists()

    torch.manual_seed(99)
    fresh = build_models(cfg)
    f_opt_g, f_opt_d = build_optimizers(*fresh, cfg)
    f_sched = make_scheduler(f_opt_g, 10, cfg.optim)
    f_sched_d = make_discriminator_scheduler(f_opt_d, 10, cfg.optim)
    step = ckpt_io.restore(ckpt_io.load(tmp_path), *fresh, f_opt_g, f_opt_d, f_sched, scheduler_d=f_sched_d)
    assert step == 7
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == expected
    for a, b in zip(nets[0].state_dict().values(), fresh[0].state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert f_opt_g.param_groups[0]["lr"] == pytest.approx(opt_g.param_groups[0]["lr"])
    assert f_sched.last_epoch == sched.last_epoch
    assert f_sched_d.last_epoch == sched_d.last_epoch == 7
    assert f_opt_d.param_groups[0]["lr"] == pytest.approx(opt_d.param_groups[0]["lr"])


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
