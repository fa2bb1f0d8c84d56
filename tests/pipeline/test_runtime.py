"""pipeline.cluster.runtime: Ray start-up and Ray's storage filesystem, on a real local Ray and moto."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pipeline import storage
from pipeline.cluster import runtime

ROOT = Path(__file__).resolve().parents[2]


def test_worker_env_carries_endpoints_and_never_a_secret(monkeypatch):
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "s3cr3t")
    monkeypatch.setenv("AWS_SESSION_TOKEN", "t0ken")
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", "pw")
    env = runtime.worker_env()
    assert env["AWS_ENDPOINT_URL"] == "http://127.0.0.1:9"
    assert env["MLFLOW_TRACKING_URI"] == "http://127.0.0.1:5000"
    assert not {"AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN", "MLFLOW_TRACKING_PASSWORD"} & set(env)
    assert "s3cr3t" not in repr(env)
    assert env["RAY_TRAIN_ENABLE_PRINT_PATCH"] == "0"  # see runtime.WORKER_ENV_DEFAULTS
    monkeypatch.setenv("RAY_TRAIN_ENABLE_PRINT_PATCH", "1")
    assert runtime.worker_env()["RAY_TRAIN_ENABLE_PRINT_PATCH"] == "1"  # the user's value wins
    assert env["MLFLOW_LOGGING_LEVEL"] == "WARNING"  # MLflow's INFO chatter off in workers too
    monkeypatch.setenv("MLFLOW_LOGGING_LEVEL", "INFO")
    assert runtime.worker_env()["MLFLOW_LOGGING_LEVEL"] == "INFO"


@pytest.mark.timeout(240)
@pytest.mark.ray  # starts a Ray and a TorchTrainer in a subprocess
def test_a_train_worker_prints_once_and_gets_its_secret_from_the_node_not_ray(tmp_path, s3_bucket):
    """A fresh Ray started by start_ray beside another local Ray; a 1-worker TorchTrainer reads
    from S3 and prints a marker.
    Ray 2.61's print patch printed it twice (without WORKER_ENV_DEFAULTS this test sees 2). The
    worker reads with the secret of the node's environment, and that secret is not in the
    runtime_env Ray stores and logs for the job."""
    storage.atomic_write_bytes(f"{s3_bucket}/probe.txt", b"read by a worker")
    secret = "node-secret-6b0d2f"  # moto accepts any secret
    script = textwrap.dedent("""
        import os
        import subprocess
        import sys
        import ray
        from ray.train import RunConfig, ScalingConfig
        from ray.train.torch import TorchTrainer
        from pipeline import storage
        from pipeline.cluster import runtime

        def work():
            assert storage.read_bytes(%(probe)r) == b"read by a worker"
            assert os.environ["AWS_SECRET_ACCESS_KEY"] == %(secret)r
            assert %(secret)r not in ray.get_runtime_context().get_runtime_env_string()
            print("MARKER-LINE", flush=True)

        # A bystander: another local Ray on the machine, as a search beside a training.
        bystander = subprocess.Popen([sys.executable, "-c", "import ray, sys; ray.init(num_cpus=1, "
                                      "include_dashboard=True, dashboard_host='127.0.0.1'); print('UP', "
                                      "flush=True); sys.stdin.read()"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        assert bystander.stdout.readline().strip() == "UP"
        runtime.start_ray(num_cpus=2)
        assert %(secret)r not in ray.get_runtime_context().get_runtime_env_string()
        TorchTrainer(work, scaling_config=ScalingConfig(num_workers=1),
                     run_config=RunConfig(storage_path=%(storage)r)).fit()
        ray.shutdown()
        bystander.communicate("", timeout=60)
    """ % {"probe": f"{s3_bucket}/probe.txt", "secret": secret, "storage": str(tmp_path / "ray")})
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=220,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), "AWS_SECRET_ACCESS_KEY": secret})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (proc.stdout + proc.stderr).count("MARKER-LINE") == 1, proc.stdout[-2000:]
    # Train's placement-group cleaner finds its own State API beside the bystander's (without
    # the port start_ray names for it, its monitor thread dies on "Found multiple active Ray
    # instances" and a stopped run's CPUs are never released).
    assert "Found multiple active Ray instances" not in proc.stdout + proc.stderr, proc.stderr[-3000:]
    assert "PreemptionWatcher" not in proc.stderr  # off on a local Ray (runtime.LOCAL_RAY_ENV)


def test_start_ray_leaves_a_running_ray_alone(ray_local):
    import ray

    before = ray.get_runtime_context().get_node_id()
    assert runtime.start_ray() is False
    assert runtime.start_ray("auto") is False
    assert ray.get_runtime_context().get_node_id() == before


def test_ray_storage_passes_local_paths_through(tmp_path):
    assert runtime.ray_storage(str(tmp_path)) == (str(tmp_path), None)
    assert runtime.ray_storage("file:///x/y") == ("file:///x/y", None)


def test_ray_storage_reaches_the_endpoint_pyarrow_would_ignore(s3_bucket):
    """A file written through the returned pyarrow filesystem is read back through fsspec."""
    path, fs = runtime.ray_storage(f"{s3_bucket}/ray")
    assert path == s3_bucket[len("s3://"):] + "/ray"
    with fs.open_output_stream(f"{path}/probe.txt") as out:
        out.write(b"written by pyarrow")
    assert storage.read_bytes(f"{s3_bucket}/ray/probe.txt") == b"written by pyarrow"


def test_ray_storage_uses_the_region_and_endpoint_the_readers_use(monkeypatch):
    monkeypatch.setenv("AWS_REGION", "eu-west-2")
    monkeypatch.setenv("AWS_DEFAULT_REGION", "us-west-1")
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")
    _, fs = runtime.ray_storage("s3://bucket/ray")
    assert fs.region == storage.s3_storage_options()["client_kwargs"]["region_name"] == "eu-west-2"
    assert storage.s3_storage_options()["client_kwargs"]["endpoint_url"] == "http://127.0.0.1:9"
