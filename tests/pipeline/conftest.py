"""Tiny datasets shared by the pipeline tests (generated once per session)."""

import pytest


def tiny_synthetic_config(**kw):
    from pipeline.sources.synthetic import SyntheticConfig

    base = dict(height=64, width=96, num_train_day_sequences=2, num_train_night_sequences=2,
                num_val_sequences=1, num_test_sequences=1, frames_per_sequence=10, num_workers=0,
                max_samples_per_shard=8)
    base.update(kw)
    return SyntheticConfig(**base)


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
    return str(ckpt_io.save(folder, step=0, job_config=job.model_dump(mode="json"), depth_net=depth_net,
                            pose_net=pose_net))
