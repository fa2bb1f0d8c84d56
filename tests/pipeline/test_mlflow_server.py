"""The shared MLflow server of infra/mlflow run as deployed (tests/fixtures/mlflow_auth.py):
basic auth, PostgreSQL for runs and users, artifacts proxied to (moto) S3. Jobs log to it as
the docs say, with MLFLOW_TRACKING_USERNAME / MLFLOW_TRACKING_PASSWORD and no S3 keys."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
from mlflow.exceptions import MlflowException

from benchmarks import common
from pipeline import tracking
from tests.fixtures.mlflow_auth import (
    ARTIFACT_BUCKET,
    ENTRYPOINT,
    start_entrypoint,
    stop_entrypoint,
)
from tests.fixtures.mlflow_writer import METRICS
from tests.pipeline.conftest import tiny_run_overrides, write_search

pytestmark = [pytest.mark.timeout(900), pytest.mark.slow]
DASP = str(Path(sys.executable).parent / "dasp")
S3_KEYS = ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN", "AWS_ENDPOINT_URL")


def job_env(user: str | None, password: str | None) -> dict[str, str]:
    """A job's environment: MLflow credentials (none where ``user`` is None), and no S3 keys
    (artifacts go through the proxy)."""
    env = {k: v for k, v in os.environ.items() if k not in S3_KEYS and not k.startswith("MLFLOW_TRACKING_")}
    if user is not None:
        env.update(MLFLOW_TRACKING_USERNAME=user, MLFLOW_TRACKING_PASSWORD=password)
    return env


def user_with(server, permission: str, experiment: str) -> tuple[str, str]:
    """A new user holding ``permission`` on ``experiment`` (created by the admin)."""
    name, password = f"user-{secrets.token_hex(3)}", secrets.token_urlsafe(16)
    server.create_user(name, password)
    server.grant(name, server.experiment_id(experiment), permission)
    return name, password


def admin_client(server, monkeypatch) -> mlflow.MlflowClient:
    for k, v in server.admin_env().items():
        monkeypatch.setenv(k, v)
    return mlflow.MlflowClient(server.url)


def bucket_keys(s3_server, prefix: str) -> list[str]:
    pages = s3_server.client().get_paginator("list_objects_v2").paginate(Bucket=ARTIFACT_BUCKET, Prefix=prefix)
    return [o["Key"] for page in pages for o in page.get("Contents", [])]


@pytest.mark.ray  # `dasp tune` starts a local Ray
def test_a_train_run_and_a_search_log_through_auth_into_postgres_and_the_bucket(
        mlflow_auth_server, s3_server, tiny_local_dataset, tmp_path, monkeypatch):
    server = mlflow_auth_server
    user, password = user_with(server, "EDIT", "auth-jobs")
    env = job_env(user, password)
    # The training names the server only by MLflow's own variable: no tracking.tracking_uri anywhere.
    overrides = [o for o in tiny_run_overrides("auth-train", 2, tiny_local_dataset, server.url, tmp_path)
                 if not o.startswith("tracking.tracking_uri=")]
    train = subprocess.run(
        [DASP, "train", *overrides,
         "stage=night_baseline", "tracking.experiment=auth-jobs", "tracking.log_checkpoints=true",
         "eval.num_pictures=1", "tracking.system_metrics=false"],
        env={**env, "MLFLOW_TRACKING_URI": server.url}, capture_output=True, text=True, timeout=600,
        stdin=subprocess.DEVNULL)
    assert train.returncode == 0, train.stderr[-3000:]
    search = write_search(tmp_path / "search", tiny_local_dataset, server.url, "auth-search", 2,
                          experiment="auth-jobs", workers_per_trial=1,
                          asha={"grace_period": 2, "reduction_factor": 2})  # no trial stopped early
    tune = subprocess.run([DASP, "tune", "--config", str(search)], env=env, capture_output=True, text=True,
                          timeout=600, stdin=subprocess.DEVNULL)
    assert tune.returncode == 0, tune.stderr[-3000:]

    client = admin_client(server, monkeypatch)
    exp = client.get_experiment_by_name("auth-jobs")
    runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    # the search's parent, its 2 trials and their seeds' trainings
    assert {"auth-train", "auth-search"} <= set(runs) and len(runs) == 6
    assert {r.info.status for r in runs.values()} == {"FINISHED"}
    # The rows are in PostgreSQL, in the database the entrypoint built its URI for.
    rows = server.postgres.psql(f"SELECT name, status FROM runs WHERE experiment_id = {exp.experiment_id}",
                                database="mlflow")
    assert sorted(rows.split()) == sorted(f"{r.info.run_name}|FINISHED" for r in runs.values())
    # The checkpoint and the pictures went through the proxy into the bucket.
    train_id = runs["auth-train"].info.run_id
    keys = bucket_keys(s3_server, f"artifacts/{exp.experiment_id}/{train_id}/")
    assert any(k.endswith("checkpoints/final/checkpoint.pt") for k in keys), keys
    assert any(k.endswith(".png") for k in keys), keys
    # The preflight's probe, outside every run's folder.
    assert f"artifacts/{exp.experiment_id}/.dasp-preflight/probe.txt" in bucket_keys(s3_server, "artifacts/")
    children = [r for r in runs.values() if r.data.tags.get("mlflow.parentRunId") == runs["auth-search"].info.run_id]
    assert len(children) == 2 and all(r.data.metrics for r in children)


@pytest.mark.parametrize("user, password", [(None, None), ("admin", "a-wrong-password-5d1f")])
def test_no_or_wrong_credentials_fail_at_start_up_in_one_line(mlflow_auth_server, tiny_local_dataset, tmp_path,
                                                               user, password):
    server = mlflow_auth_server
    t0 = time.monotonic()
    proc = subprocess.run([DASP, "train", *tiny_run_overrides("auth-refused", 2, tiny_local_dataset, server.url,
                                                              tmp_path), "stage=night_baseline"],
                          env=job_env(user, password), capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith(f"dasp train: error: MLflow at {server.url} refused the job: 401"), lines[-5:]
    assert "MLFLOW_TRACKING_PASSWORD" in lines[-1] and "Traceback" not in proc.stderr
    assert password is None or password not in proc.stdout + proc.stderr
    assert not [p for p in (tmp_path / "runs").rglob("*") if p.is_file()]  # nothing trained or written
    assert time.monotonic() - t0 < 120


def test_a_reader_reads_runs_but_cannot_write(mlflow_auth_server, monkeypatch):
    server = mlflow_auth_server
    admin = admin_client(server, monkeypatch)
    exp_id = server.experiment_id("auth-read")
    run_id = admin.create_run(exp_id, run_name="by-admin").info.run_id
    admin.log_metric(run_id, "x", 1.0, step=1)
    reader, password = user_with(server, "READ", "auth-read")
    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", reader)
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", password)
    client = mlflow.MlflowClient(server.url)
    assert [r.info.run_id for r in client.search_runs([exp_id])] == [run_id]
    assert client.get_run(run_id).data.metrics == {"x": 1.0}
    with pytest.raises(MlflowException) as refused:
        client.log_metric(run_id, "x", 2.0, step=2)
    assert refused.value.get_http_status_code() == 403
    with pytest.raises(tracking.TrackingError, match=r"403 .*EDIT on experiment 'auth-read'"):
        with tracking.run(server.url, "auth-read", tracking.RunSpec("by-reader", "reader")):
            pass
    assert [m.value for m in admin.get_metric_history(run_id, "x")] == [1.0]


def _process_group(pid: int) -> list[int]:
    """The pids of ``pid``'s process group: the server and its workers."""
    group, members = os.getpgid(pid), []
    for proc_dir in Path("/proc").iterdir():
        if proc_dir.name.isdigit():
            try:
                if os.getpgid(int(proc_dir.name)) == group:
                    members.append(int(proc_dir.name))
            except ProcessLookupError:
                continue
    return members


def test_the_admin_password_is_in_no_file_argument_or_log(mlflow_auth_server):
    server = mlflow_auth_server
    secret = server.admin_password
    left = [p for p in server.tmp_dir.rglob("*") if p.is_file()]
    assert left, "the entrypoint's auth config is where TMPDIR says"
    assert not [p for p in left if secret in p.read_text(errors="replace")]
    assert secret not in server.log_path.read_text(errors="replace")
    args = []
    for pid in _process_group(server.process.pid):
        try:
            args.append(Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace"))
        except OSError:
            continue
    assert len(args) >= 2  # the server and its workers
    assert not [a for a in args if secret in a]


def _group_cpu_s(pid: int) -> float:
    """CPU seconds used so far by the processes of ``pid``'s process group."""
    total = 0.0
    for member in _process_group(pid):
        try:
            total += common.process_cpu_s(member)
        except OSError:
            continue
    return total


def test_a_password_is_hashed_once_per_worker_and_minute_not_per_request(mlflow_auth_server, monkeypatch):
    """Each check of a basic-auth password is a scrypt hash (about 0.1 s of CPU); a training run
    makes a request per logged batch. The entrypoint turns on MLflow's credential cache
    (MLFLOW_AUTH_CACHE_TTL_SECONDS, 60 s), so 40 requests cost the server far less than 40
    hashes; a bad value is refused by name before the server starts."""
    from werkzeug.security import check_password_hash, generate_password_hash

    server = mlflow_auth_server
    (ini,) = [p for p in server.tmp_dir.rglob("basic_auth_*.ini")]
    assert "auth_cache_ttl_seconds = 60" in ini.read_text().splitlines()
    stored = generate_password_hash("a-password-of-some-length")
    started = time.process_time()
    check_password_hash(stored, "a-password-of-some-length")
    one_hash_s = time.process_time() - started
    client = admin_client(server, monkeypatch)
    client.search_experiments()  # each of the 2 workers may hash once: not counted
    client.search_experiments()
    before = _group_cpu_s(server.process.pid)
    for _ in range(40):
        client.search_experiments()
    spent = _group_cpu_s(server.process.pid) - before
    assert spent < 40 * one_hash_s / 4, (spent, one_hash_s)

    env = dict(server.env, MLFLOW_AUTH_CACHE_TTL_SECONDS="soon")
    refused = subprocess.run([sys.executable, str(ENTRYPOINT)], env=env, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 1 and "MLFLOW_AUTH_CACHE_TTL_SECONDS='soon'" in refused.stderr


def _writers(uri: str, experiment: str, count: int, steps: int, kib: int, env: dict) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-m", "tests.fixtures.mlflow_writer", uri, experiment, f"w{i}",
                              str(steps), str(kib)], env=env, stdout=subprocess.PIPE, text=True,
                             cwd=str(Path(__file__).resolve().parents[2]))
            for i in range(count)]


def test_concurrent_writers_lose_no_point_and_leave_no_run_running(mlflow_auth_server, monkeypatch):
    server = mlflow_auth_server
    user, password = user_with(server, "EDIT", "auth-load")
    writers, steps = 8, 200  # a search's worth of trials logging at once
    procs = _writers(server.url, "auth-load", writers, steps, 16, job_env(user, password))
    results = [json.loads(p.communicate(timeout=600)[0].strip().splitlines()[-1]) for p in procs]
    assert [p.returncode for p in procs] == [0] * writers
    client = admin_client(server, monkeypatch)
    for result in results:
        run = client.get_run(result["run_id"])
        assert run.info.status == "FINISHED"
        for key in METRICS:
            assert sorted(m.step for m in client.get_metric_history(result["run_id"], key)) == list(range(1, steps + 1))
        assert sorted(a.path for a in client.list_artifacts(result["run_id"], "blobs")) == ["blobs/blob0.bin",
                                                                                          "blobs/blob1.bin"]
    exp = client.get_experiment_by_name("auth-load")
    assert not client.search_runs([exp.experiment_id], filter_string="attributes.status = 'RUNNING'")


def test_a_server_restart_mid_run_keeps_every_point_in_postgres(mlflow_auth_server, monkeypatch):
    """The server is killed (its whole process group) while a run logs, then started again on
    the same database and port: the points kept during the outage all arrive, once each."""
    server = mlflow_auth_server
    client = admin_client(server, monkeypatch)
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    exp_id = server.experiment_id("auth-restart")
    run_id = client.create_run(exp_id, run_name="restart").info.run_id
    logger = tracking.RunLogger(server.url, run_id)
    for step in (1, 2, 3):
        logger.metrics({"train/loss": 1.0 / step}, step=step)
    logger.flush()
    stop_entrypoint(server.process, kill=True)
    for step in (4, 5, 6):
        logger.metrics({"train/loss": 1.0 / step}, step=step)
    with pytest.warns(UserWarning, match="unreachable.*points are kept"):
        logger.flush()
    assert logger.outage
    port = int(server.url.rsplit(":", 1)[1])
    server.process = start_entrypoint(server.env, port, server.log_path)
    for step in (7, 8):
        logger.metrics({"train/loss": 1.0 / step}, step=step)
    logger.finish("FINISHED", wait_s=60)
    assert not logger.outage
    assert sorted(m.step for m in client.get_metric_history(run_id, "train/loss")) == list(range(1, 9))
    count = server.postgres.psql(f"SELECT count(*) FROM metrics WHERE run_uuid = '{run_id}'", database="mlflow")
    assert int(count) == 8


def test_an_artifact_store_that_refuses_writes_is_found_before_the_run(mlflow_auth_server, tmp_path, monkeypatch):
    """A second server on the same database whose proxy points at a bucket that does not exist:
    tracking.run fails in setup, with one line naming the store, and no run is created."""
    server = mlflow_auth_server
    from tests.fixtures.s3 import free_port

    env = dict(server.env, MLFLOW_ARTIFACTS_DESTINATION="s3://no-such-bucket/artifacts")
    port = free_port()
    proc = start_entrypoint(env, port, tmp_path / "server.log", workers=1)
    url = f"http://127.0.0.1:{port}"
    try:
        client = admin_client(server, monkeypatch)
        t0 = time.monotonic()
        with pytest.raises(tracking.TrackingError, match=r"artifact store mlflow-artifacts:/\d+ refuses writes"):
            with tracking.run(url, "auth-no-bucket", tracking.RunSpec("never", "never")):
                pytest.fail("the block must not run")
        assert time.monotonic() - t0 < 60
        exp = client.get_experiment_by_name("auth-no-bucket")
        assert not client.search_runs([exp.experiment_id])
    finally:
        stop_entrypoint(proc)
