"""A resumed run equals the uninterrupted one: the same weights, optimiser state and game,
bit for bit, after a crash between checkpoints (in-process DASP, priors and EMA on)."""

import pytest
import torch

from pipeline import checkpoint as ckpt_io
from pipeline.config import load_job_config


def _tensors(tree, prefix=""):
    """Every tensor and scalar of a (nested) state dict, by path."""
    if torch.is_tensor(tree):
        return {prefix: tree}
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _tensors(sub, f"{prefix}/{key}").items()}
    if isinstance(tree, (list, tuple)):
        return {k: v for i, sub in enumerate(tree) for k, v in _tensors(sub, f"{prefix}/{i}").items()}
    return {prefix: tree}


@pytest.fixture(scope="module")
def local_priors(tiny_local_dataset, random_teacher, tmp_path_factory):
    from pipeline.teacher.config import TeacherConfig
    from pipeline.teacher.job import run_teacher

    out = str(tmp_path_factory.mktemp("priors") / "priors")
    run_teacher(TeacherConfig(windows_url=tiny_local_dataset, checkpoint=random_teacher, out_url=out,
                              executor="local", tracking={"enabled": False}))
    return out


def test_a_dasp_run_resumed_after_a_crash_equals_the_uninterrupted_one(tiny_local_dataset, local_priors, tmp_path,
                                                                       capsys):
    from pipeline.train.driver import train

    def job(name, extra=()):
        # 4 steps an epoch: the checkpoint of step 3 is inside epoch 0, and the resumed run
        # crosses into epoch 1, so both the stream's catching up and its next epoch are tested.
        return load_job_config(None, [
            f"name={name}", "stage=dasp", f"data.windows_url={tiny_local_dataset}", f"data.prior_url={local_priors}",
            "method.model.height=64", "method.model.width=96", "method.optim.batch_size=2",
            "method.optim.ema_decay=0.9", "method.game.fake_pool_size=2", "data.reader.num_workers=0",
            "train.num_workers=0", "train.max_steps=7", "train.steps_per_epoch=4", "train.checkpoint_every=3",
            "train.eval_every=3", "train.log_every=1", "eval.max_val_samples=2", "eval.num_pictures=0",
            f"train.storage_path={tmp_path}", "tracking.enabled=false", *extra])

    straight = ckpt_io.load(train(job("straight")).checkpoint_path)
    crashing = job("crashed", ["train.fail_at_step=4"])  # after the step-3 checkpoint
    with pytest.raises(RuntimeError, match="fault injected at step 4"):
        train(crashing)
    capsys.readouterr()
    resumed = ckpt_io.load(train(crashing).checkpoint_path)
    assert "resumed from step 3" in capsys.readouterr().out
    assert resumed["extra"]["resumed_from"] == [3] and resumed["step"] == straight["step"] == 7

    for part in ("depth_net", "depth_net_train", "pose_net", "discriminator", "opt_g", "opt_d", "game", "ranks"):
        want, got = _tensors(straight[part]), _tensors(resumed[part])
        assert want.keys() == got.keys(), part
        differ = [k for k in want if not (torch.equal(want[k], got[k]) if torch.is_tensor(want[k])
                                          else want[k] == got[k])]
        assert not differ, f"{part} differs from the uninterrupted run at {differ[:5]}"
    assert straight["extra"]["best"] == resumed["extra"]["best"]


def test_a_resume_at_another_epoch_size_says_it_cannot_go_on_exactly(tiny_local_dataset, tmp_path, capsys):
    """A checkpoint written at 4 steps an epoch, resumed at 3 (the batch or the data changed):
    the stream's place and the draws cannot be the uninterrupted run's, and the log says so."""
    from pipeline.train.driver import train

    def job(per_epoch, steps):
        return load_job_config(None, [
            "name=resized", "stage=night_baseline", f"data.windows_url={tiny_local_dataset}",
            "method.model.height=64", "method.model.width=96", "method.optim.batch_size=2", "data.reader.num_workers=0",
            "train.num_workers=0", f"train.max_steps={steps}", f"train.steps_per_epoch={per_epoch}",
            "train.checkpoint_every=2", "train.eval_every=100", "eval.max_val_samples=2", "eval.num_pictures=0",
            f"train.storage_path={tmp_path}", "tracking.enabled=false"])

    train(job(4, 2))
    capsys.readouterr()
    assert ckpt_io.load(train(job(3, 4)).checkpoint_path)["step"] == 4
    out = capsys.readouterr().out
    assert "resumed from step 2" in out
    assert "written by 1 rank(s) at 4 steps an epoch, this run has 1 at 3: the data and random draws" in out


def test_a_rank_state_is_restored_only_on_as_many_ranks():
    from dasp.game import Game, GameConfig

    game = Game(GameConfig(), torch.Generator().manual_seed(1))
    state = {"ranks": [ckpt_io.rank_state(game), ckpt_io.rank_state(game)]}
    assert ckpt_io.restore_rank_state(state, 1, 2, game) is True
    assert ckpt_io.restore_rank_state(state, 0, 1, game) is False  # written by 2 ranks
    assert ckpt_io.restore_rank_state({"ranks": None}, 0, 1, game) is False  # before ranks were saved
    torch.manual_seed(5)
    saved = ckpt_io.rank_state(game)
    drawn = torch.rand(3)
    ckpt_io.restore_rank_state({"ranks": [saved]}, 0, 1, game)
    assert torch.equal(torch.rand(3), drawn)  # the RNG is back where it was saved
