"""MLflow as its users know it: the standard source tags, the run's note, its shard datasets
as inputs and system metrics, checked through a real `mlflow server`'s REST API."""

import contextlib
import json
import os
import threading
import time
import urllib.request
from pathlib import Path

import mlflow
import pytest

from pipeline import tracking
from pipeline.config import load_job_config
from pipeline.shards import manifest_sha256
from pipeline.tracking import redact
from tests.conftest import REPO_ROOT
from tests.pipeline.conftest import tiny_run_overrides

pytestmark = pytest.mark.timeout(300)


def _rest(server: str, path: str) -> dict:
    with urllib.request.urlopen(f"{server}/api/2.0/mlflow/{path}", timeout=30) as r:
        return json.load(r)


def test_redact_hides_credentials_in_keys_and_urls():
    out = redact.redact({"aws_secret_access_key": "x", "url": "s3://user:pw@host/b", "lr": 1e-4})
    assert out == {"aws_secret_access_key": "***", "url": "s3://***@host/b", "lr": 1e-4}


def test_redact_text_survives_another_thread_changing_the_environment(monkeypatch):
    """MLflow's telemetry thread sets and removes a variable while texts are redacted: on
    os.environ.items() that raised KeyError about 60 times in these 20000 calls."""
    monkeypatch.setenv("DASP_TEST_TOKEN", "tok-123456")
    stop = threading.Event()

    def churn():
        while not stop.is_set():
            os.environ["_DASP_CHURN"] = os.environ["DASP_CHURN_PASSWORD"] = "pw-654321"
            os.environ.pop("_DASP_CHURN", None)
            os.environ.pop("DASP_CHURN_PASSWORD", None)

    thread = threading.Thread(target=churn, daemon=True)
    thread.start()
    try:
        outs = {redact.redact_text("key tok-123456 in a line") for _ in range(20000)}
    finally:
        stop.set()
        thread.join()
    assert outs == {"key *** in a line"}


def test_source_tags_name_the_entry_point_and_commit(monkeypatch):
    monkeypatch.setattr("sys.argv", [str(Path(REPO_ROOT) / "jobs" / "train.py")])
    tags = tracking.source_tags()
    assert tags["mlflow.source.name"] == "jobs/train.py" and tags["mlflow.source.type"] == "JOB"
    commit = tracking.git_commit()
    assert tags.get("mlflow.source.git.commit") == (commit if commit != "unknown" else None)
    monkeypatch.setattr("sys.argv", ["/usr/local/bin/dasp"])
    assert tracking.source_tags()["mlflow.source.type"] == "LOCAL"


def test_training_run_has_standard_tags_note_inputs_and_system_metrics(tiny_local_dataset, mlflow_server, tmp_path):
    from pipeline.train.driver import train

    job = load_job_config(None, tiny_run_overrides("std-fields", 3, tiny_local_dataset, mlflow_server, tmp_path) + [
        "stage=day", "eval.max_val_samples=4", "tracking.log_model=false", "tracking.system_metrics_interval_s=0.5"])
    result = train(job)
    run = _rest(mlflow_server, f"runs/get?run_id={result.run_id}")["run"]
    tags = {t["key"]: t["value"] for t in run["data"]["tags"]}
    assert tags["mlflow.source.type"] in ("LOCAL", "JOB") and tags["mlflow.source.name"]
    if tracking.git_commit() != "unknown":
        assert tags["mlflow.source.git.commit"] == tracking.git_commit()
    note = tags["mlflow.note.content"]
    assert note.startswith("Stage day: day windows of ") and "3 steps at 64x96" in note
    assert "Final validation abs_rel@60" in note and "constant-depth predictor" in note
    assert run["info"]["status"] == "FINISHED"

    (entry,) = run["inputs"]["dataset_inputs"]
    dataset = entry["dataset"]
    assert dataset["digest"] == manifest_sha256(tiny_local_dataset)[:16]
    assert json.loads(dataset["source"])["uri"] == tiny_local_dataset and dataset["source_type"] == "local"
    profile = json.loads(dataset["profile"])
    assert profile["kind"] == "windows" and profile["samples"]["train/day"] > 0
    assert profile["num_samples"] == sum(profile["samples"].values())
    assert {t["key"]: t["value"] for t in entry["tags"]} == {"mlflow.data.context": "training"}

    metrics = {m["key"] for m in run["data"]["metrics"]}
    assert {"system/cpu_utilization_percentage", "system/system_memory_usage_megabytes"} <= metrics
    assert "train/loss_self" in metrics and "val/abs_rel_60" in metrics


def test_registered_model_has_a_signature_and_loads_by_models_uri(tiny_local_dataset, mlflow_server, tmp_path):
    import mlflow

    from pipeline.config import EvalConfig
    from pipeline.evaluate import evaluate_checkpoint
    from pipeline.study.run import write_priors_in_process
    from pipeline.train.driver import train

    job = load_job_config(None, tiny_run_overrides("registry", 2, tiny_local_dataset, mlflow_server, tmp_path) + [
        "stage=day", "tracking.system_metrics=false", "tracking.registered_model=dasp-test"])
    result = train(job)
    versions = _rest(mlflow_server, "registered-models/search")["registered_models"]
    (model,) = [m for m in versions if m["name"] == "dasp-test"]
    (version,) = model["latest_versions"]
    assert version["run_id"] == result.run_id
    client = mlflow.MlflowClient(mlflow_server)
    client.set_registered_model_alias("dasp-test", "champion", version["version"])
    info = mlflow.models.get_model_info(f"models:/dasp-test/{version['version']}")
    assert info.signature is not None and tuple(info.signature.inputs.to_dict()[0]["tensor-spec"]["shape"]) == (-1, 3, 64, 96)
    assert tuple(info.signature.outputs.to_dict()[0]["tensor-spec"]["shape"]) == (-1, 1, 64, 96)
    from pipeline.train.finalise import model_requirements

    requirements = mlflow.pyfunc.get_model_dependencies(f"models:/dasp-test/{version['version']}")
    assert Path(requirements).read_text().split() == model_requirements()  # listed, not inferred

    # The registered model is accepted wherever a checkpoint is: evaluation and the teacher job.
    local = evaluate_checkpoint(result.checkpoint_path, tiny_local_dataset, "test", EvalConfig(num_pictures=0))
    by_alias = evaluate_checkpoint("models:/dasp-test@champion", tiny_local_dataset, "test", EvalConfig(num_pictures=0),
                                   tracking_uri=mlflow_server)
    assert by_alias.metrics[60.0]["abs_rel"] == pytest.approx(local.metrics[60.0]["abs_rel"], rel=1e-6)
    summary = write_priors_in_process(tiny_local_dataset, f"models:/dasp-test/{version['version']}",
                                      str(tmp_path / "priors"), mlflow_server, "registry")
    assert summary["shards_written"] > 0 and summary["frames"] > 0
    _serve_and_predict(mlflow_server, result, tmp_path)


def _serve_and_predict(tracking_uri: str, result, tmp_path) -> None:
    """The logged model in users' hands: `dasp predict --model runs:/RUN/model`, and the real
    `mlflow models serve` on the registered alias answering /invocations (the README's curl)."""
    import json
    import subprocess
    import sys
    import time
    import urllib.request

    import numpy as np
    import torch
    from PIL import Image

    from dasp.inference import DepthPredictor
    from pipeline.cli import main
    from tests.fixtures.s3 import free_port

    predictor = DepthPredictor.load(result.checkpoint_path, device="cpu")
    x = torch.rand(2, 3, 64, 96, generator=torch.Generator().manual_seed(0))
    Image.fromarray((x[0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)).save(tmp_path / "frame.png")
    assert main(["predict", "--model", f"runs:/{result.run_id}/model", "--tracking-uri", tracking_uri,
                 "--out", str(tmp_path / "pred"), "--format", "npy", "--quiet", str(tmp_path / "frame.png")]) == 0
    from pipeline.predict import read_image

    expected = predictor(read_image(str(tmp_path / "frame.png"))[None])[0][0, 0].numpy()
    np.testing.assert_allclose(np.load(tmp_path / "pred" / "frame_depth.npy"), expected, rtol=1e-5, atol=1e-5)

    port = free_port()
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking_uri, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    serve = subprocess.Popen([f"{bin_dir}/mlflow", "models", "serve", "-m", "models:/dasp-test@champion",
                              "--env-manager", "local", "--host", "127.0.0.1", "-p", str(port)],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.time() + 120
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/ping", timeout=2)
                break
            except OSError:
                assert serve.poll() is None, serve.stderr.read().decode()[-2000:]
                assert time.time() < deadline, "mlflow models serve did not answer /ping in 120 s"
                time.sleep(1)
        request = urllib.request.Request(f"http://127.0.0.1:{port}/invocations",
                                         data=json.dumps({"inputs": x.tolist()}).encode(),
                                         headers={"Content-Type": "application/json"})
        try:
            answer = json.loads(urllib.request.urlopen(request, timeout=60).read())
        except urllib.error.HTTPError as err:
            raise AssertionError(err.read().decode()[-1500:]) from None
    finally:
        os.killpg(serve.pid, 15)
        serve.wait(timeout=30)
    with torch.no_grad():
        depth = predictor.as_module()(x).numpy()
    np.testing.assert_allclose(np.asarray(answer["predictions"], dtype=np.float32), depth, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("error, status", [(None, "FINISHED"), (RuntimeError("boom"), "FAILED"),
                                           (KeyboardInterrupt(), "KILLED")])
def test_run_context_ends_the_run_with_its_outcome(mlflow_store, error, status):
    import mlflow

    with pytest.raises(type(error)) if error else contextlib.nullcontext():
        spec = tracking.RunSpec("r", f"k-{status}", params={"lr": 1e-4}, description="what this run is")
        with tracking.run(mlflow_store, "lifecycle", spec) as logger:
            logger.metrics({"x": 1.0}, step=1)
            if error:
                raise error
    run = mlflow.MlflowClient(mlflow_store).get_run(logger.run_id)
    assert run.info.status == status
    assert run.data.metrics["x"] == 1.0  # buffered points are flushed on every outcome
    assert run.data.tags["mlflow.note.content"] == "what this run is" and run.data.params["lr"] == "0.0001"
    assert ("dasp.error" in run.data.tags) == (status == "FAILED")
    if status == "FAILED":
        assert run.data.tags["dasp.error"] == "RuntimeError: boom"


def test_disabled_run_logs_nothing(mlflow_store, tmp_path):
    with tracking.run(mlflow_store, "off", tracking.RunSpec("r", "k"), enabled=False) as logger:
        logger.metrics({"x": 1.0}, step=1)
        logger.flush()
        logger.text("t", "a.txt")
        logger.finish()
    assert logger.run_id is None
    assert [p.name for p in tmp_path.iterdir()] == ["mlflow.db"]  # the empty store; no artifact folder
    client = mlflow.MlflowClient(mlflow_store)
    assert client.get_experiment_by_name("off") is None and client.search_runs(["0"]) == []


def test_mlflow_server_down_mid_run_loses_no_point(tmp_path, monkeypatch, capsys):
    """The server stops in the middle of a run: logging warns and goes on, the points wait,
    and they all reach the server, once each, when it is back on the same port."""
    from tests.fixtures.services import start_mlflow_server, stop_mlflow_server

    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")  # train's default (tracking.request_retries)
    url, proc = start_mlflow_server(tmp_path)
    port = int(url.rsplit(":", 1)[1])
    try:
        run_id = mlflow.MlflowClient(url).create_run(
            mlflow.MlflowClient(url).create_experiment("outage")).info.run_id
        logger = tracking.RunLogger(url, run_id)
        for step in (1, 2, 3):
            logger.metrics({"train/loss": 1.0 / step}, step=step)
        logger.flush()
        stop_mlflow_server(proc)

        t0 = time.monotonic()
        for step in (4, 5, 6):
            logger.metrics({"train/loss": 1.0 / step}, step=step)
        with pytest.warns(UserWarning, match=f"MLflow at {url} is unreachable.*points are kept"):
            logger.flush()
            logger.tag("dasp.note", "logged while the server was down")
            logger.flush()
        assert logger.outage and time.monotonic() - t0 < 30  # a warning, not a stall or a crash

        url, proc = start_mlflow_server(tmp_path, port)
        for step in (7, 8):
            logger.metrics({"train/loss": 1.0 / step}, step=step)
        logger.finish("FINISHED", wait_s=30)
        assert not logger.outage and "is back" in capsys.readouterr().out
        run = mlflow.MlflowClient(url).get_run(run_id)
        steps = sorted(m.step for m in mlflow.MlflowClient(url).get_metric_history(run_id, "train/loss"))
        assert steps == list(range(1, 9))
        assert run.data.tags["dasp.note"] == "logged while the server was down"
        assert run.info.status == "FINISHED"
    finally:
        stop_mlflow_server(proc)


@pytest.mark.slow  # a 60-step run across a server restart, about 100 s
def test_training_goes_on_through_an_mlflow_outage(tiny_local_dataset, tmp_path):
    """`dasp train` (in-process) loses its server after its first points and gets it back on
    the same port: the run trains to its last step, exits 0, and every point arrives once."""
    import os
    import subprocess
    import sys

    from tests.fixtures.services import start_mlflow_server, stop_mlflow_server

    url, proc = start_mlflow_server(tmp_path)
    port = int(url.rsplit(":", 1)[1])
    steps = 60
    cmd = [sys.executable, "-m", "pipeline.cli", "train", "stage=night_baseline",
           *tiny_run_overrides("outage-train", steps, tiny_local_dataset, url, tmp_path),
           "train.eval_every=10", "train.log_every=2", "tracking.system_metrics=false", "tracking.log_model=false"]
    job = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
                           env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    try:
        client = mlflow.MlflowClient(url)
        deadline, before = time.monotonic() + 240, []
        while not before and time.monotonic() < deadline and job.poll() is None:
            experiment = client.get_experiment_by_name("outage-train")
            runs = client.search_runs([experiment.experiment_id]) if experiment else []
            before = client.get_metric_history(runs[0].info.run_id, "train/loss_self") if runs else []
            time.sleep(0.2)
        assert before and job.poll() is None, "the run never logged a point, or ended before the outage"
        stop_mlflow_server(proc)
        time.sleep(5)
        url, proc = start_mlflow_server(tmp_path, port)
        out, err = job.communicate(timeout=300)
        assert job.returncode == 0, err[-3000:]
        assert "is unreachable" in err and "is back" in out + err
        run = client.get_run(runs[0].info.run_id)
        history = sorted(m.step for m in client.get_metric_history(run.info.run_id, "train/loss_self"))
        assert max(m.step for m in before) < steps
        assert history == list(range(2, steps + 1, 2))
        assert run.info.status == "FINISHED"
    finally:
        if job.poll() is None:
            job.kill()
        stop_mlflow_server(proc)


def test_no_credential_reaches_mlflow_or_the_log(tiny_local_dataset, mlflow_server, tmp_path, monkeypatch, capfd):
    """Credentials in the environment and in the tracking URL appear in no param, tag, note,
    dataset source or profile, artifact (checkpoints and the model included) or log line."""
    from pipeline.cli import main

    secrets = {"AWS_SECRET_ACCESS_KEY": "env-secret-4f7a1c", "AWS_SESSION_TOKEN": "env-token-9b2e6d",
               "MLFLOW_TRACKING_PASSWORD": "env-password-3c8d0e"}
    for name, value in secrets.items():
        monkeypatch.setenv(name, value)
    url_secret = "url-secret-7e5a2b"
    uri = mlflow_server.replace("http://", f"http://dasp-user:{url_secret}@")
    assert main(["train", *tiny_run_overrides("secrets", 2, tiny_local_dataset, uri, tmp_path), "stage=night_baseline",
                 "eval.num_pictures=2", "tracking.log_checkpoints=true", "tracking.system_metrics=false"]) == 0
    markers = [*secrets.values(), url_secret]
    logs = "".join(capfd.readouterr())
    assert "[night_baseline] validation at step 2" in logs
    assert not [m for m in markers if m in logs], [line for line in logs.splitlines() if url_secret in line]

    client = mlflow.MlflowClient(mlflow_server)
    (run,) = client.search_runs([client.get_experiment_by_name("secrets").experiment_id])
    record = json.dumps(_rest(mlflow_server, f"runs/get?run_id={run.info.run_id}"))  # params, tags, inputs
    assert run.data.tags["mlflow.note.content"] and '"dataset"' in record
    assert not [m for m in markers if m in record]
    local = Path(mlflow.artifacts.download_artifacts(run_id=run.info.run_id, dst_path=str(tmp_path / "art"),
                                                     tracking_uri=mlflow_server))
    files = [p for p in local.rglob("*") if p.is_file()]
    assert any(p.name == "checkpoint.pt" for p in files) and any(p.name == "config.yaml" for p in files)
    leaked = [(p.name, m) for p in files for m in markers if m.encode() in p.read_bytes()]
    assert leaked == []
    saved = Path(next(iter((tmp_path / "runs" / "secrets").glob("checkpoint_*")))) / "checkpoint.pt"
    assert not [m for m in markers if m.encode() in saved.read_bytes()]


def test_run_page_renders_in_headless_chromium(tiny_local_dataset, mlflow_server, chromium):
    """The MLflow UI's run page, rendered by a real browser, names the run, its note and its dataset."""
    import subprocess

    spec = tracking.RunSpec("dasp-ui-run", "ui/check", resume=False, datasets=[(tiny_local_dataset, "training")],
                            description="Stage night_baseline: a UI check.")
    with tracking.run(mlflow_server, "ui-check", spec) as logger:
        logger.metrics({"train/loss_self": 0.5}, step=1)
    experiment = mlflow.MlflowClient(mlflow_server).get_experiment_by_name("ui-check").experiment_id
    page = f"{mlflow_server}/#/experiments/{experiment}/runs/{logger.run_id}"
    proc = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                           "--virtual-time-budget=20000", "--dump-dom", page],
                          capture_output=True, text=True, timeout=180, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    dom = proc.stdout
    for text in ("dasp-ui-run", "Stage night_baseline: a UI check.", "windows:synthetic"):
        assert text in dom, f"{text!r} is not on the rendered run page"
