"""pipeline.runtime: Ray start-up and Ray's storage filesystem, on a real local Ray and moto."""

from __future__ import annotations

from pipeline import runtime, storage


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
