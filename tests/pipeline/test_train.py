"""Distributed training on a real local Ray, with shards and checkpoints on moto S3 and a
real MLflow store. These are the slowest tests: each TorchTrainer costs ~20 s of start-up."""

import math
import re
import tempfile
from pathlib import Path

import mlflow
import numpy as np
import pytest
import torch

from dasp.schedule import lr_at
from pipeline import checkpoint as ckpt_io
from pipeline.config import EvalConfig, load_job_config
from pipeline.evaluate import evaluate_predictions
from pipeline.shards import eval_loader, read_manifest
from tests.pipeline.conftest import tiny_synthetic_config

pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def s3_data(s3_server, ray_local, random_teacher):
    """Tiny windows and their priors (teacher job on Ray Data), both on moto S3."""
    from pipeline.sources.synthetic import generate_dataset
    from pipeline.teacher.config import TeacherConfig
    from pipeline.teacher.job import run_teacher

    bucket = "train-tests"
    s3_server.client().create_bucket(Bucket=bucket)
    windows = f"s3://{bucket}/synthetic"
    generate_dataset(tiny_synthetic_config(), windows, progress=False)
    priors = f"s3://{bucket}/priors"
    run_teacher(TeacherConfig(windows_url=windows, checkpoint=random_teacher, out_url=priors,
                              tracking={"enabled": False}))
    return windows, priors, bucket


def _job(name, overrides):
    base = ["method.model.height=64", "method.model.width=96", "method.optim.batch_size=2",
            "data.reader.num_workers=0", "eval.max_val_samples=4", "eval.num_pictures=2", f"name={name}"]
    return load_job_config(None, base + overrides)


@pytest.mark.slow  # 2 Ray Train workers
def test_two_worker_dasp_run_on_s3_logs_everything(s3_data, mlflow_store, s3_server, tmp_path, monkeypatch):
    windows, priors, bucket = s3_data
    from pipeline.train.driver import train

    # The local copies of the final and best checkpoints (the caller's, ~400 MB each) go in
    # this test's folder, removed with it, not in the machine's temp folder.
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))

    job = _job("dasp-s3", [
        "stage=dasp", f"data.windows_url={windows}", f"data.prior_url={priors}",
        "train.num_workers=2", "method.optim.batch_size=4",  # global: 2 per worker
        "train.max_steps=8", "train.eval_every=4", "train.checkpoint_every=4",
        "train.log_every=1", f"train.storage_path=s3://{bucket}/runs", f"tracking.tracking_uri={mlflow_store}",
        "method.optim.lr_start=5e-4", "method.optim.lr_peak=5e-4", "method.optim.warmup_steps=0",
        # Every stabiliser of the game on, through DDP: R1's double backward, the pool, spectral
        # norm, and a guard on a hair trigger, whose decision must agree on both ranks.
        "method.game.r1_gamma=1", "method.game.r1_every=2", "method.game.fake_pool_size=4",
        "method.discriminator.spectral_norm=true", "method.game.guard_gap=0.02",
        "method.game.guard_release=0.01", "method.game.guard_window=1",
    ])
    result = train(job)
    assert result.checkpoint_path is not None
    assert Path(result.checkpoint_path).is_relative_to(tmp_path) and Path(result.best_checkpoint_path).is_relative_to(tmp_path)
    state = ckpt_io.load(result.checkpoint_path)
    assert state["step"] == 8 and state["discriminator"] is not None and state["opt_d"] is not None
    assert len(state["game"]["pool"]) == 4 and len(state["game"]["guard"]["gaps"]) == 1
    # The best checkpoint on validation is kept beside the final one, in the run's storage.
    best = ckpt_io.load(result.best_checkpoint_path)
    assert best["step"] in (4, 8) and best["extra"]["best"] == pytest.approx(result.metrics["best_val_abs_rel_60"])
    assert best["discriminator"] is not None and best["opt_g"] is None and best["opt_d"] is None  # for scoring
    assert 0 < result.startup_s < 300 and "worker_started_unix" not in result.metrics  # Ray's share, told apart

    client = mlflow.MlflowClient(mlflow_store)
    run = client.get_run(result.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["method.loss.lambda_proj"] == "0.5"
    assert run.data.params["stage"] == "dasp"
    assert run.data.tags["stage"] == "dasp" and len(run.data.tags["windows_manifest_sha256"]) == 64
    history = [m.value for m in sorted(client.get_metric_history(result.run_id, "train/loss_self"), key=lambda m: m.step)]
    assert len(history) == 8
    assert np.mean(history[-3:]) < np.mean(history[:3]), history
    assert {"train/loss_g", "train/loss_d", "train/loss_r1", "train/d_gap", "val/abs_rel_60", "val/a1_40"} <= set(run.data.metrics)
    skipped = [m.value for m in client.get_metric_history(result.run_id, "train/d_skipped")]
    assert len(skipped) == 8 and set(skipped) <= {0.0, 1.0}
    assert state["game"]["guard"]["skipped"] == sum(skipped)
    if sum(skipped):  # the guard engaged at least once: said so as a tag
        assert run.data.tags["dasp.game_guard"].split(" at step ")[0] in ("engaged", "released")
    assert 0 < run.data.metrics["val/abs_rel_60"] < 10
    artifacts = {a.path for a in client.list_artifacts(result.run_id)}
    assert {"config.yaml", "depth", "checkpoints"} <= artifacts
    saved = {a.path for a in client.list_artifacts(result.run_id, "checkpoints")}
    assert {"checkpoints/final", "checkpoints/best"} <= saved
    pictures = [a.path for a in client.list_artifacts(result.run_id, "depth")]
    assert any(p.endswith(".png") for p in pictures)
    # Checkpoints went to S3 through Ray's storage.
    keys = [o["Key"] for o in s3_server.client().list_objects_v2(Bucket=bucket, Prefix="runs/dasp-s3/").get("Contents", [])]
    assert any(k.endswith("checkpoint.pt") for k in keys) and "runs/dasp-s3/best/checkpoint.pt" in keys
    # The MLflow model loads and predicts depth for one frame.
    model = mlflow.pytorch.load_model(f"runs:/{result.run_id}/model")
    out = model(torch.rand(1, 3, 64, 96))
    assert out.shape == (1, 1, 64, 96) and torch.isfinite(out).all()


def test_killed_worker_restarts_from_checkpoint_in_the_same_run(tiny_local_dataset, mlflow_store, tmp_path, ray_local):
    """A worker process is SIGKILLed at step 4 (as the OOM killer does); Ray restarts the group
    from the step-3 checkpoint.

    Here: the same step count and lr schedule, restored state (each rank's own random state
    and game, saved in rank order), one MLflow run, no step logged twice. That a resume goes on
    bit for bit as the uninterrupted run is test_resume's (in-process, where both runs are cheap)."""
    from pipeline.train.driver import train

    job = _job("faulty", [
        "stage=night_baseline", f"data.windows_url={tiny_local_dataset}", "train.num_workers=2",
        "method.optim.batch_size=4",  # global: 2 per worker
        "train.max_steps=8", "train.checkpoint_every=3", "train.eval_every=4", "train.log_every=1",
        "train.fail_at_step=4", "train.fail_mode=sigkill", "train.max_failures=1", f"train.storage_path={tmp_path}",
        f"tracking.tracking_uri={mlflow_store}", "tracking.log_model=false",
    ])
    result = train(job)
    assert "sigkill" in (tmp_path / "faulty" / ".fault_injected").read_text()
    state = ckpt_io.load(result.checkpoint_path)
    assert state["step"] == 8
    assert state["extra"]["resumed_from"] == [3]  # the step-3 checkpoint, not a fresh start
    ranks = state["ranks"]
    assert len(ranks) == 2 and not torch.equal(ranks[0]["rng"]["torch"], ranks[1]["rng"]["torch"])
    client = mlflow.MlflowClient(mlflow_store)
    exp = client.get_experiment_by_name(job.tracking.experiment)
    assert len(client.search_runs([exp.experiment_id])) == 1
    steps = [m.step for m in client.get_metric_history(result.run_id, "train/loss_self")]
    assert sorted(steps) == list(range(1, 9)), steps
    lrs = {m.step: m.value for m in client.get_metric_history(result.run_id, "train/lr")}
    assert sorted(lrs) == list(range(1, 9))
    per_epoch = state["extra"].get("steps_per_epoch") or 1
    for step, lr in lrs.items():
        assert lr == pytest.approx(lr_at(step - 1, per_epoch, job.method.optim), rel=1e-6)


def test_evaluation_of_perfect_and_scaled_predictors(tiny_local_dataset):
    class Peek:
        def __init__(self, loader):
            self.loader, self.current = loader, None

        def __iter__(self):
            for batch in self.loader:
                self.current = batch
                yield batch

    for scale in (1.0, 2.0):
        peek = Peek(eval_loader(tiny_local_dataset, split="test", batch_size=3, domain="night"))
        result = evaluate_predictions(lambda images, s=scale, p=peek: s * p.current["depth"], peek, EvalConfig())
        assert result.count == read_manifest(tiny_local_dataset).counts()[("test", "night")] > 0
        for cap in (40.0, 60.0):
            assert result.metrics[cap]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
            assert result.metrics[cap]["rmse"] == pytest.approx(0.0, abs=1e-4)
            assert result.metrics[cap]["a1"] == 1.0
    # A wrong predictor scores worse, and finitely.
    peek = Peek(eval_loader(tiny_local_dataset, split="test", batch_size=3, domain="night"))
    bad = evaluate_predictions(lambda images: 1.0 / (peek.current["depth"] + 1.0), peek, EvalConfig())
    assert bad.metrics[60.0]["abs_rel"] > 0.2 and math.isfinite(bad.metrics[60.0]["rmse"])


def test_fault_injection_refuses_remote_run_storage():
    """train.fail_at_step's once-only marker is a local file: on s3:// it would be silently
    ignored, so the job refuses before any work."""
    from pipeline.config import ConfigError
    from pipeline.train.driver import train

    job = _job("fault-on-s3", ["stage=night_baseline", "train.fail_at_step=2",
                               "train.storage_path=s3://some-bucket/runs", "tracking.enabled=false"])
    with pytest.raises(ConfigError, match=r"train\.fail_at_step needs a local train\.storage_path.*s3://some-bucket"):
        train(job)


def test_config_errors_name_the_field_before_ray_starts():
    from pipeline.config import ConfigError

    with pytest.raises(ConfigError, match=r"method\.loss\.lambda_phot"):
        load_job_config(None, ["method.loss.lambda_phot=0.3"])
    with pytest.raises(ConfigError, match=r"train\.num_workers"):
        load_job_config(None, ["train.num_workers=-1"])
    with pytest.raises(ConfigError, match=r"method\.model\.height"):
        load_job_config(None, ["method.model.height=100"])


def test_batch_size_is_global_and_split_across_workers():
    from pipeline.train.stages import per_worker_batch

    job = load_job_config(None, ["method.optim.batch_size=8", "train.num_workers=4"])
    assert per_worker_batch(job, 4) == 2 and per_worker_batch(job, 1) == 8
    with pytest.raises(ValueError, match=r"batch_size=8.*num_workers=3"):
        per_worker_batch(job, 3)


def test_teacher_and_baseline_train_monodepth2_loss_unless_asked_otherwise():
    from pipeline.train.stages import method_for_stage

    for stage in ("day", "night_baseline"):
        method = method_for_stage(load_job_config(None, [f"stage={stage}"]))
        loss = method.loss
        assert (loss.lambda_photo, loss.lambda_smooth, loss.use_geom, loss.use_proj) == (1.0, 1e-3, False, False)
        assert not method.discriminator.enabled
        dasp_terms = method_for_stage(load_job_config(None, [f"stage={stage}", "method.loss.baseline_loss=dasp"]))
        assert dasp_terms.loss.lambda_smooth == 0.1 and dasp_terms.loss.use_proj
    dasp = method_for_stage(load_job_config(None, ["stage=dasp", "data.prior_url=somewhere"]))
    assert dasp.discriminator.enabled and dasp.loss.use_proj and dasp.loss.lambda_smooth == 0.1


def test_truncated_latest_checkpoint_falls_back_to_the_previous_one(tiny_local_dataset, tmp_path, capsys):
    """A crash while writing leaves the newest checkpoint truncated: resume says so, continues
    from the previous complete one and ends at the requested step."""
    from pipeline.train.driver import train

    def job(steps):
        return _job("truncated", [
            "stage=night_baseline", f"data.windows_url={tiny_local_dataset}", "train.num_workers=0",
            f"train.max_steps={steps}", "train.checkpoint_every=2", "train.eval_every=100",
            "train.num_checkpoints_kept=2", f"train.storage_path={tmp_path}", "tracking.enabled=false"])

    train(job(4))
    folders = sorted((tmp_path / "truncated").glob("checkpoint_*"))
    assert [ckpt_io.load(f)["step"] for f in folders] == [2, 4]
    newest = folders[-1] / ckpt_io.FILENAME
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])
    (tmp_path / "truncated" / "checkpoint_000009.partial").mkdir()  # a copy cut short: never read
    capsys.readouterr()
    result = train(job(6))
    out = capsys.readouterr().out
    assert f"{newest}: truncated or not a torch checkpoint" in out and "falling back" in out
    assert "resumed from step 2" in out
    # The stage's closing line: its best validation, at which step, and its wall time.
    assert re.search(r"\[night_baseline\] truncated done in \d+ s: best validation abs_rel@60 [\d.]+ "
                     r"\([\d.]+x a constant\) at step 6", out), out[-2000:]
    assert ckpt_io.load(result.checkpoint_path)["step"] == 6
    assert result.startup_s == 0.0 and "worker_started_unix" not in result.metrics  # in-process: no Ray
    assert not (tmp_path / "truncated" / "checkpoint_000009.partial").exists()

    for folder in (tmp_path / "truncated").glob("checkpoint_*"):  # nothing loads: stop, say why
        (folder / ckpt_io.FILENAME).write_bytes(b"")
    with pytest.raises(ckpt_io.CheckpointError, match="none of the run's 2 checkpoints loads.*is empty"):
        train(job(8))


def test_validation_and_dasp_eval_score_a_checkpoint_the_same(tiny_local_dataset, tmp_path):
    """One prediction path: the in-training validation of a depth net and `dasp eval` of its
    checkpoint give the same metrics on the same frames, also when the net runs at a size other
    than the frames' (64x96 here, the net 96x128: both resize the disparity back bilinearly)."""
    from dasp.config import MethodConfig
    from dasp.step import build_models
    from pipeline.evaluate import EvalFrames, evaluate_checkpoint, evaluate_depth_net

    job = load_job_config(None, ["stage=day", "method.model.height=96", "method.model.width=128"])
    torch.manual_seed(0)
    net, pose_net, _ = build_models(MethodConfig.model_validate(job.method.model_dump()), with_discriminator=False)
    checkpoint = str(ckpt_io.save(tmp_path, ckpt_io.Parts(net, pose_net), step=0,
                                  job_config=job.model_dump(mode="json")))
    net.train()
    during = evaluate_depth_net(net, EvalFrames(tiny_local_dataset, "test", "night"), job.method, EvalConfig())
    assert net.training  # given back in the mode it came in
    after = evaluate_checkpoint(checkpoint, tiny_local_dataset, "test", EvalConfig(), device="cpu")
    assert during.count == after.count > 0 and during.keys == after.keys
    for cap in (40.0, 60.0):
        for name, value in after.metrics[cap].items():
            assert during.metrics[cap][name] == pytest.approx(value, rel=1e-5, abs=1e-6), (cap, name)
