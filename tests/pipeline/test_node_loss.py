"""A whole node lost mid-run: a two-node Ray cluster on loopback (a second `ray start
--address` on this machine), whose second raylet is SIGKILLed once the first checkpoint
exists. With `train.min_workers: 1` the run goes on from that checkpoint on the node that
remains, and ends at the same step, in one MLflow run, with no step logged twice."""

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mlflow
import psutil
import pytest

from pipeline import checkpoint as ckpt_io
from tests.fixtures.s3 import free_port

pytestmark = [pytest.mark.ray, pytest.mark.timeout(600)]

RAY = str(Path(sys.executable).with_name("ray"))
# After a node is lost, Ray Train (its TrainController) reads the cluster's CPUs through Ray
# Data's AutoscalingCoordinator, which refreshes every 20 s and hears of the death only once
# the GCS has declared it, by default after 5 failed health checks 3 s apart. Until then the
# controller retries on 2 workers and waits out its 60 s worker-group start timeout: 80 s from
# the kill to the resumed step, measured. A killed raylet refuses at once, so 3 checks 0.5 s
# apart should find it in about 1.5 s (a live one under load must miss 3 answers of 3 s in a
# row), and a start timeout of 25 s outlasts the coordinator's refresh. The timeout bounds only
# the placement group's reservation (WorkerGroup._start_impl), not the workers' start-up, and a
# timed-out start is a controller error, which Ray Train retries without limit
# (`controller_failure_limit=-1`) and does not charge to `max_failures`: a slow start costs
# time, not the run. Measured alone, 2026-12-24: the test's call 139 s as it was, 116 s with the
# health checks only, 90 s with both (41 s from the kill to the resumed step).
FAST_NODE_LOSS = {"RAY_health_check_period_ms": "500", "RAY_health_check_timeout_ms": "3000",
                  "RAY_health_check_failure_threshold": "3", "RAY_TRAIN_WORKER_GROUP_START_TIMEOUT_S": "25"}


def _ray_start(*args: str) -> None:
    proc = subprocess.run([RAY, "start", "--disable-usage-stats", *args], capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=120, env={**os.environ, **FAST_NODE_LOSS})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


def _processes_of(gcs_address: str, temp_dir: str) -> list[psutil.Process]:
    """Every process of this cluster (and of no other Ray on the machine, e.g. the tests' own)."""
    found = []
    for proc in psutil.process_iter(["cmdline"]):
        cmdline = " ".join(proc.info["cmdline"] or [])
        if gcs_address in cmdline or temp_dir in cmdline:
            found.append(proc)
    return found


@pytest.fixture
def two_node_cluster():
    """Head (1 CPU) and a second node (1 CPU, its raylet on a known port) on loopback."""
    port, node_manager_port = free_port(), free_port()
    temp_dir = tempfile.mkdtemp(prefix="dasp-ray-")  # short: Ray's socket paths must fit 107 bytes
    _ray_start("--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=true",
               "--dashboard-host=127.0.0.1", f"--dashboard-port={free_port()}", f"--temp-dir={temp_dir}")
    gcs = f"127.0.0.1:{port}"
    try:
        _ray_start(f"--address={gcs}", "--num-cpus=1", f"--node-manager-port={node_manager_port}")
        yield gcs, node_manager_port
    finally:
        victims = _processes_of(gcs, temp_dir)
        for proc in victims:
            try:
                proc.kill()
            except psutil.Error:
                pass
        psutil.wait_procs(victims, timeout=30)
        shutil.rmtree(temp_dir, ignore_errors=True)


def _raylet(node_manager_port: int) -> psutil.Process:
    for proc in psutil.process_iter(["name", "cmdline"]):
        cmdline = " ".join(proc.info["cmdline"] or [])
        if "raylet" in (proc.info["name"] or "") and f"--node_manager_port={node_manager_port}" in cmdline:
            return proc
    raise AssertionError(f"no raylet with node manager port {node_manager_port}")


def _checkpoints(storage: Path) -> list[Path]:
    return sorted(p for p in storage.glob("node-loss/checkpoint_*") if p.is_dir())


def _committed(storage: Path) -> bool:
    """Whether Ray Train has registered a checkpoint (every worker reported it), not only
    written its folder: the controller's snapshot then lists it."""
    snapshot = storage / "node-loss" / "checkpoint_manager_snapshot.json"
    try:
        return "checkpoint_" in snapshot.read_text()
    except OSError:
        return False


def test_node_lost_mid_run_goes_on_with_the_workers_left(two_node_cluster, tiny_local_dataset, mlflow_store, tmp_path):
    gcs, node_manager_port = two_node_cluster
    storage = tmp_path / "runs"
    argv = [sys.executable, "-m", "pipeline.cli", "train", "--address", gcs, "stage=night_baseline",
            f"data.windows_url={tiny_local_dataset}", "name=node-loss", f"train.storage_path={storage}",
            "train.num_workers=2", "train.min_workers=1", "train.max_failures=1", "train.max_steps=12",
            "train.checkpoint_every=3", "train.eval_every=100", "train.log_every=1", "data.reader.num_workers=0",
            "method.model.height=64", "method.model.width=96", "method.optim.batch_size=2",
            "eval.max_val_samples=2", f"tracking.tracking_uri={mlflow_store}", "tracking.log_model=false",
            "tracking.system_metrics=false"]
    log = (tmp_path / "train.log").open("w")
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None and not _committed(storage):
            time.sleep(0.2)
        assert proc.poll() is None, (tmp_path / "train.log").read_text()[-3000:]
        raylet = _raylet(node_manager_port)
        for proc_ in [raylet, *raylet.children(recursive=True)]:  # the node is gone, with its worker
            proc_.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=400) == 0, (tmp_path / "train.log").read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    output = (tmp_path / "train.log").read_text()
    final = _checkpoints(storage)[-1]
    assert ckpt_io.load(final)["step"] == 12
    assert re.search(r"resumed from step [1-9]\d* on 1 worker", output), output[-3000:]  # on what remains
    client = mlflow.MlflowClient(mlflow_store)
    (run,) = client.search_runs([client.get_experiment_by_name("dasp").experiment_id])
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "train/loss_self")]
    assert sorted(steps) == list(range(1, 13)), steps
    assert run.info.status == "FINISHED"
