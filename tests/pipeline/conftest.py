"""Tiny datasets shared by the pipeline tests (generated once per session)."""

from pathlib import Path

import pytest
import yaml


def tiny_synthetic_config(**kw):
    from pipeline.sources.synthetic import SyntheticConfig

    base = dict(height=64, width=96, num_train_day_sequences=2, num_train_night_sequences=2,
                num_val_sequences=1, num_test_sequences=1, frames_per_sequence=10, num_workers=0,
                max_samples_per_shard=8)
    base.update(kw)
    return SyntheticConfig(**base)


def s3_dataset(s3_server, bucket: str, config) -> str:
    """A synthetic dataset in ``bucket`` (created if missing) under a prefix of its own.

    A module-scoped fixture can be built twice on one xdist worker: `--dist loadgroup` hands
    out ungrouped tests one by one, so a module's tests may come between other modules', and
    pytest tears the fixture down in between. A fixed prefix then held the first build's
    manifest, and the second build failed with FileExistsError (seen in a run, 2026-12-24)."""
    import uuid

    from pipeline.sources.synthetic import generate_dataset

    client = s3_server.client()
    if bucket not in {b["Name"] for b in client.list_buckets()["Buckets"]}:
        client.create_bucket(Bucket=bucket)
    url = f"s3://{bucket}/windows-{uuid.uuid4().hex[:8]}"
    generate_dataset(config, url, progress=False)
    return url


@pytest.fixture(scope="session")
def tiny_local_dataset(tmp_path_factory):
    from pipeline.sources.synthetic import generate_dataset

    url = str(tmp_path_factory.mktemp("tiny-data") / "synthetic")
    generate_dataset(tiny_synthetic_config(), url, progress=False)
    return url


@pytest.fixture(scope="session")
def random_teacher(tmp_path_factory):
    """A day-stage checkpoint file with random (seeded) weights at 64x96."""
    import torch

    from dasp.config import MethodConfig
    from dasp.step import build_models
    from pipeline import checkpoint as ckpt_io
    from pipeline.config import JobConfig

    job = JobConfig.model_validate({"stage": "day", "method": {"model": {"height": 64, "width": 96}}})
    torch.manual_seed(0)
    depth_net, pose_net, _ = build_models(MethodConfig.model_validate(job.method.model_dump()), with_discriminator=False)
    folder = tmp_path_factory.mktemp("teacher")
    return str(ckpt_io.save(folder, ckpt_io.Parts(depth_net, pose_net), step=0,
                            job_config=job.model_dump(mode="json")))


def tiny_run_overrides(name: str, steps: int, dataset: str, tracking_uri: str, tmp_path) -> list[str]:
    """Overrides of a tiny in-process run that validates and checkpoints at its last step,
    logged to experiment ``name``."""
    return [f"name={name}", "method.model.height=64", "method.model.width=96", "method.optim.batch_size=2",
            "data.reader.num_workers=0", f"data.windows_url={dataset}", "train.num_workers=0",
            f"train.max_steps={steps}", f"train.eval_every={steps}", f"train.checkpoint_every={steps}",
            f"train.storage_path={tmp_path / 'runs'}", "eval.max_val_samples=2", "eval.num_pictures=0",
            f"tracking.tracking_uri={tracking_uri}", f"tracking.experiment={name}", "tracking.log_checkpoints=false"]


def write_search(folder: Path, data_url: str, tracking_uri: str, name: str, num_samples: int,
                 space: dict | None = None, steps: int = 4, experiment: str = "tune-tests", **extra) -> Path:
    """base.yaml (a tiny night-baseline training) and tune.yaml that refers to it relatively."""
    folder.mkdir(parents=True, exist_ok=True)
    base = {
        "name": "never-used", "stage": "night_baseline",
        "method": {"model": {"height": 64, "width": 96}, "optim": {"batch_size": 2, "warmup_steps": 0}},
        "data": {"windows_url": data_url, "loader_workers": 0, "reader": {"num_workers": 0}},
        "train": {"num_workers": 2, "max_steps": steps, "eval_every": 2, "checkpoint_every": steps,
                  "log_every": 2, "num_checkpoints_kept": 1, "storage_path": str(folder / "plain-runs")},
        "eval": {"max_val_samples": 4, "num_pictures": 0},
        "tracking": {"tracking_uri": tracking_uri, "experiment": experiment, "log_model": False},
    }
    (folder / "base.yaml").write_text(yaml.safe_dump(base))
    search = {
        "name": name, "base": "base.yaml", "num_samples": num_samples, "max_concurrent_trials": 2,
        "workers_per_trial": 1, "seed": 0, "storage_path": str(folder / "searches"),
        "asha": {"grace_period": 1, "reduction_factor": 2},
        "space": space or {
            "method.optim.lr_peak": {"type": "loguniform", "lower": 1e-4, "upper": 1e-3},
            "eval.min_depth": {"type": "choice", "values": [0.001, 20.0]},
        },
        **extra,
    }
    path = folder / "tune.yaml"
    path.write_text(yaml.safe_dump(search, sort_keys=False))
    return path
