"""MLflow tracking: run creation in the driver, logging from rank 0, redacted params.

Default store: ``sqlite:///`` in the working folder, artifacts next to it (MLflow 3.18 refuses
the file store). Remote servers and S3 artifact stores work through the usual MLflow env vars.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock  # patch.dict: os.environ set for a block, then restored

import mlflow
from mlflow.data.dataset_source_registry import resolve_dataset_source
from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities import Dataset, DatasetInput, InputTag, Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.models import infer_signature
from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository
from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

from pipeline.shards import identified_manifest
from pipeline.tracking.errors import ModelNotFound, TrackingError
from pipeline.tracking.redact import quiet_credential_urls, redact, redact_text


def git_commit() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.check_output(
            ["git", "rev-parse", "HEAD"], cwd=root, stderr=subprocess.DEVNULL, text=True
        ).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def source_tags() -> dict[str, str]:
    """MLflow's standard source tags, so that the UI's Source column and commit link work:
    the entry point (a ``jobs/*.py`` script on a cluster is a JOB, the ``dasp`` CLI LOCAL)."""
    entry = Path(sys.argv[0]) if sys.argv and sys.argv[0] else Path("python")
    root = Path(__file__).resolve().parents[2]
    try:
        name = str(entry.resolve().relative_to(root))
    except ValueError:
        name = entry.name
    tags = {"mlflow.source.name": name, "mlflow.source.type": "JOB" if name.startswith("jobs/") else "LOCAL"}
    commit = git_commit()
    if commit != "unknown":
        tags["mlflow.source.git.commit"] = commit
    return tags


def log_datasets(tracking_uri: str, run_id: str, inputs: list[tuple[str, str]]) -> None:
    """Log shard datasets as the run's MLflow inputs: ``inputs`` is [(dataset URL, context)],
    e.g. ("s3://b/night", "training"). Each carries its URL as source, its manifest's sha256
    as digest and the samples per split/domain as profile, so the UI's Datasets panel shows
    which windows and which priors a run used."""
    entries = []
    for url, context in inputs:
        manifest, digest = identified_manifest(url)
        counts: dict[str, int] = {}
        for shard in manifest.shards:
            key = f"{shard.split}/{shard.domain}"
            counts[key] = counts.get(key, 0) + shard.num_samples
        with warnings.catch_warnings():  # a local path matches two equivalent local sources
            warnings.filterwarnings("ignore", message="The specified dataset source can be interpreted")
            source = resolve_dataset_source(url)
        meta = MetaDataset(source, name=f"{manifest.kind}:{url.rstrip('/').rsplit('/', 1)[-1]}",
                           digest=digest[:16]).to_dict()
        profile = json.dumps({"kind": manifest.kind, "num_samples": sum(counts.values()), "samples": counts})
        dataset = Dataset(name=redact_text(meta["name"]), digest=meta["digest"], source_type=meta["source_type"],
                          source=redact_text(meta["source"]), profile=redact_text(profile))
        entries.append(DatasetInput(dataset, tags=[InputTag("mlflow.data.context", context)]))
    if entries:
        mlflow.MlflowClient(tracking_uri).log_inputs(run_id, datasets=entries)


@contextlib.contextmanager
def system_metrics(tracking_uri: str, run_id: str | None, enabled: bool = True, interval_s: float = 10.0):
    """MLflow's system metrics (CPU, memory, disk, network; GPU where pynvml finds one) for the
    run while the block runs, sampled every ``interval_s`` seconds in a background thread."""
    monitor = None
    if enabled and run_id:
        monitor = SystemMetricsMonitor(run_id, sampling_interval=interval_s, samples_before_logging=1,
                                       resume_logging=True, tracking_uri=tracking_uri)
        monitor.start()
    try:
        yield monitor
    finally:
        if monitor is not None:
            monitor.finish()


def _artifact_root_for(tracking_uri: str) -> str | None:
    """Artifacts next to a local sqlite db, so one folder holds a whole demo."""
    if tracking_uri.startswith("sqlite:///"):
        db = Path(tracking_uri[len("sqlite:///") :])
        return (db.parent / "mlartifacts").resolve().as_uri()
    return None


def refusal(tracking_uri: str, experiment: str, status: int | None, code: str = "") -> TrackingError | None:
    """The :class:`TrackingError` for an HTTP 401 / 403 from MLflow, saying what to set; else None."""
    where = f"MLflow at {redact_text(tracking_uri)}"
    if status == 401:
        return TrackingError(f"{where} refused the job: 401 {code or 'UNAUTHENTICATED'} (no or wrong credentials: "
                             "set MLFLOW_TRACKING_USERNAME and MLFLOW_TRACKING_PASSWORD)")
    if status == 403:
        return TrackingError(f"{where} refused the job: 403 {code or 'PERMISSION_DENIED'} (the user in "
                             f"MLFLOW_TRACKING_USERNAME needs EDIT on experiment {experiment!r})")
    return None


@contextlib.contextmanager
def refusals_named(tracking_uri: str, experiment: str):
    """MLflow's 401 / 403 as a :class:`TrackingError` (:func:`refusal`)."""
    try:
        yield
    except MlflowException as err:
        named = refusal(tracking_uri, experiment, err.get_http_status_code(), err.error_code)
        if named is None:
            raise
        raise named from None


# The preflight's HTTP retries: MLflow's default (7, backoff 2) takes about 4 min to give up
# on an artifact store answering 500 (a missing bucket behind the proxy, measured 251 s).
PREFLIGHT_RETRIES = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1", "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1"}


def check_artifact_store(tracking_uri: str, experiment: str, artifact_location: str) -> None:
    """Write a probe under the experiment's artifact location, through the same artifact
    repository the run will use (proxied ``mlflow-artifacts:``, ``s3://``, files): a store
    that refuses writes fails here, not at the run's first artifact. The probe stays (one small
    file, ``.dasp-preflight/probe.txt``, overwritten by every job, outside every run's folder):
    deleting it through the proxy needs MANAGE on the experiment, which a job's user lacks."""
    try:
        with mock.patch.dict(os.environ, PREFLIGHT_RETRIES), tempfile.TemporaryDirectory() as tmp:
            repo = get_artifact_repository(artifact_location.rstrip("/") + "/.dasp-preflight")
            probe = Path(tmp) / "probe.txt"
            probe.write_text("dasp preflight: the artifact store takes writes\n")
            repo.log_artifact(str(probe))
    except Exception as err:  # noqa: BLE001 - every store fails in its own way; the message names it
        response = getattr(err, "response", None)  # requests' HTTPError from the proxied store
        named = refusal(tracking_uri, experiment, getattr(response, "status_code", None))
        if named is not None:
            raise named from None
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0][:300]
        raise TrackingError(f"MLflow at {redact_text(tracking_uri)}: the artifact store {artifact_location} "
                            f"refuses writes ({redact_text(reason)})") from None


def setup(tracking_uri: str, experiment: str, artifact_location: str | None = None):
    """Create the store and the experiment (driver side), or find them; returns the
    experiment (``.experiment_id``, ``.artifact_location``). A 401 / 403 is a :class:`TrackingError`."""
    quiet_credential_urls(tracking_uri)
    if tracking_uri.startswith("sqlite:///"):
        Path(tracking_uri[len("sqlite:///") :]).parent.mkdir(parents=True, exist_ok=True)
    mlflow.set_tracking_uri(tracking_uri)
    client = mlflow.MlflowClient(tracking_uri)
    with refusals_named(tracking_uri, experiment):
        exp = client.get_experiment_by_name(experiment)
        if exp is None:
            location = artifact_location or _artifact_root_for(tracking_uri)
            try:
                exp = client.get_experiment(client.create_experiment(experiment, artifact_location=location))
            except MlflowException as err:
                if err.error_code != "RESOURCE_ALREADY_EXISTS":
                    raise
                # Jobs started together (a search's trials, writers in bench_mlflow) race to create it.
                exp = client.get_experiment_by_name(experiment)
    return exp


def client(tracking_uri: str):
    """An ``MlflowClient`` of the store: how the study and search reports read runs."""
    return mlflow.MlflowClient(tracking_uri)


def log_pytorch_model(tracking_uri: str, run_id: str, module, example, output, extra_files: list[str],
                      registered_model: str | None, pip_requirements: list[str]) -> None:
    """Log ``module`` as the run's MLflow pytorch model ``model`` (signature inferred from
    ``example`` -> ``output``), registered as ``registered_model`` when set."""
    mlflow.set_tracking_uri(tracking_uri)
    with mlflow.start_run(run_id=run_id):
        mlflow.pytorch.log_model(module, name="model", input_example=example,
                                 signature=infer_signature(example, output), extra_files=extra_files,
                                 registered_model_name=registered_model, pip_requirements=pip_requirements)


def download_model(uri: str, dst: str, tracking_uri: str | None) -> Path:
    """Download a registered model (``models:/NAME/VERSION`` or ``@ALIAS``) into ``dst``;
    :class:`ModelNotFound` with the registry's one-line reason when it cannot."""
    try:
        return Path(mlflow.artifacts.download_artifacts(artifact_uri=uri, dst_path=dst, tracking_uri=tracking_uri))
    except MlflowException as err:
        raise ModelNotFound((str(err.message).strip().splitlines() or ["unknown"])[0][:200]) from None


def find_run(tracking_uri: str, experiment_id: str, run_key: str) -> str | None:
    """The run that an earlier attempt of the same job created (tag ``dasp.run_key``)."""
    client = mlflow.MlflowClient(tracking_uri)
    runs = client.search_runs(
        [experiment_id], filter_string=f"tags.`dasp.run_key` = '{run_key}'", max_results=1
    )
    return runs[0].info.run_id if runs else None


@dataclass(frozen=True)
class RunSpec:
    """What a run is: its ``name``, the ``key`` a resume finds it by (tag ``dasp.run_key``), its
    params and tags, whether to ``resume`` the run of that key, its parent (a search's or a
    study's run), ``datasets`` [(URL, context)] as its inputs, and ``description`` as its note."""

    name: str
    key: str
    params: dict[str, Any] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)
    resume: bool = True
    parent_run_id: str | None = None
    datasets: list[tuple[str, str]] | None = None
    description: str | None = None


def start_run(tracking_uri: str, experiment_id: str, spec: RunSpec) -> str:
    """Create (or, on resume, reuse) the run of ``spec`` in the driver and return its id. The run
    gets MLflow's standard source tags (:func:`source_tags`), the description as its note
    (``mlflow.note.content``) and the datasets as its inputs."""
    run_key, description, parent_run_id = spec.key, spec.description, spec.parent_run_id
    client = mlflow.MlflowClient(tracking_uri)
    if spec.resume:
        existing = find_run(tracking_uri, experiment_id, run_key)
        if existing:
            client.set_terminated(existing, status="RUNNING")
            return existing
    all_tags = {"dasp.run_key": run_key, "git_commit": git_commit(), **source_tags(), **spec.tags}
    if description:
        all_tags["mlflow.note.content"] = description
    if parent_run_id:
        all_tags["mlflow.parentRunId"] = parent_run_id
    all_tags = {k: redact_text(v) for k, v in all_tags.items()}
    run = client.create_run(experiment_id, run_name=redact_text(spec.name), tags=all_tags)
    log_params(tracking_uri, run.info.run_id, spec.params)
    if spec.datasets:
        log_datasets(tracking_uri, run.info.run_id, spec.datasets)
    return run.info.run_id


@contextlib.contextmanager
def run(tracking_uri: str, experiment: str, spec: RunSpec, artifact_location: str | None = None,
        enabled: bool = True):
    """The one MLflow run lifecycle: create (or resume) the run with the standard tags
    (:func:`start_run` of ``spec``), yield its :class:`RunLogger`, and end it FINISHED when the block
    completes, KILLED on Ctrl-C or SystemExit (stopped from outside, e.g. Tune reclaiming a
    trial), FAILED otherwise, with the error as tag ``dasp.error``. Disabled, it yields a
    logger that logs nothing (``run_id`` None)."""
    if not enabled:
        yield RunLogger(tracking_uri, None, enabled=False)
        return
    exp = setup(tracking_uri, experiment, artifact_location)
    # The preflight, before a run exists: only a job that is about to log needs the store to take writes.
    check_artifact_store(tracking_uri, experiment, exp.artifact_location)
    experiment_id = exp.experiment_id
    with refusals_named(tracking_uri, experiment):
        run_id = start_run(tracking_uri, experiment_id, spec)
    logger = RunLogger(tracking_uri, run_id)
    status = "FAILED"
    try:
        yield logger
        status = "FINISHED"
    except (KeyboardInterrupt, SystemExit):
        status = "KILLED"
        raise
    except BaseException as err:
        logger.tag("dasp.error", f"{type(err).__name__}: {err}"[:4000])  # where the user looks first
        raise
    finally:
        logger.finish(status)


def log_params(tracking_uri: str, run_id: str, params: dict[str, Any]) -> None:
    client = mlflow.MlflowClient(tracking_uri)
    items = [Param(k, str(v)[:6000]) for k, v in redact(params).items()]
    for i in range(0, len(items), 100):
        client.log_batch(run_id, params=items[i : i + 100])


class RunLogger:
    """Rank-0 logger bound to one run. Metric points are buffered and flushed before each
    report to Ray; after a restart, :meth:`skip_logged_steps` keeps any step from being logged twice.

    An MLflow server that is down does not stop training: a failed flush keeps its points,
    a failed tag, text, image or artifact is kept as well, a warning says so once per outage,
    and everything is sent, in order, at the next flush that reaches the server."""

    def __init__(self, tracking_uri: str, run_id: str, enabled: bool = True):
        self.tracking_uri = tracking_uri
        self.run_id = run_id
        self.enabled = enabled
        self._pending: list = []
        self._deferred: list = []  # calls that failed while the server was unreachable
        self._logged_through = -1  # steps up to here reached MLflow before a restart (-1: none)
        self.outage = False
        if enabled:
            quiet_credential_urls(tracking_uri)
            self.client = mlflow.MlflowClient(tracking_uri)

    def _call(self, fn, *args) -> None:
        """``fn(*args)`` now if nothing is waiting and the server answers, else kept for later."""
        self._deferred.append((fn, args))
        self._send_deferred()

    def _send_deferred(self) -> bool:
        while self._deferred:
            fn, args = self._deferred[0]
            try:
                fn(*args)
            except Exception as err:  # noqa: BLE001 - connection refused, 5xx, timeouts
                if not self.outage:
                    warnings.warn(f"MLflow at {self.tracking_uri} is unreachable ({type(err).__name__}: "
                                  f"{str(err)[:200]}); training goes on and the points are kept until it is back",
                                  stacklevel=3)
                self.outage = True
                return False
            self._deferred.pop(0)
        if self.outage:
            print(f"MLflow at {self.tracking_uri} is back; the kept points were sent", flush=True)
        self.outage = False
        return True

    def skip_logged_steps(self, key: str) -> int:
        """After a restart: points of steps that already reached MLflow for ``key`` (before the
        checkpoint the run resumed from was committed, say) are not logged again. Returns that step."""
        if self.enabled:
            try:
                self._logged_through = max((m.step for m in self.client.get_metric_history(self.run_id, key)),
                                           default=-1)
            except Exception as err:  # noqa: BLE001 - MLflow down: the checkpoint's guarantee still holds
                warnings.warn(f"MLflow at {self.tracking_uri}: cannot read {key}'s last step ({err})", stacklevel=2)
        return self._logged_through

    def metrics(self, values: dict[str, float], step: int) -> None:
        if not self.enabled or step <= self._logged_through:
            return
        now = int(time.time() * 1000)
        self._pending.extend(Metric(k, float(v), now, step) for k, v in values.items())

    def flush(self) -> None:
        if not self.enabled:
            return
        for i in range(0, len(self._pending), 500):
            self._deferred.append((self._log_metrics, (self._pending[i : i + 500],)))
        self._pending = []
        self._send_deferred()

    def _log_metrics(self, batch: list) -> None:
        self.client.log_batch(self.run_id, metrics=batch)

    def discard(self) -> None:
        self._pending = []

    def image(self, image, artifact_file: str) -> None:
        if self.enabled:
            self._call(lambda: self.client.log_image(self.run_id, image, artifact_file=artifact_file))

    def text(self, text: str, artifact_file: str) -> None:
        if self.enabled:
            self._call(self.client.log_text, self.run_id, redact_text(text), artifact_file)

    def artifact(self, local_path: str, artifact_path: str | None = None) -> None:
        """Sent now, not kept: the file may be temporary (the best checkpoint is also in the
        run's storage, and is logged again at its next improvement)."""
        if not self.enabled:
            return
        try:
            self.client.log_artifact(self.run_id, local_path, artifact_path)
        except Exception as err:  # noqa: BLE001
            warnings.warn(f"MLflow at {self.tracking_uri}: {local_path} not logged as "
                          f"{artifact_path or 'an artifact'} ({type(err).__name__}: {str(err)[:200]})", stacklevel=2)

    def tag(self, key: str, value: str) -> None:
        if self.enabled:
            self._call(self.client.set_tag, self.run_id, key, redact_text(value))

    def note(self, text: str) -> None:
        """The run's description in the MLflow UI (the standard tag ``mlflow.note.content``)."""
        self.tag("mlflow.note.content", text)

    def finish(self, status: str = "FINISHED", wait_s: float = 120.0) -> None:
        """Send what is kept and end the run; an unreachable server is waited for up to
        ``wait_s`` seconds (with backoff), then a warning says what was not sent."""
        if not self.enabled:
            return
        self.flush()
        self._call(lambda: self.client.set_terminated(self.run_id, status=status))
        deadline, delay = time.monotonic() + wait_s, 1.0
        while self._deferred and time.monotonic() < deadline:
            time.sleep(min(delay, max(deadline - time.monotonic(), 0.0)))
            delay = min(2 * delay, 15.0)
            self._send_deferred()
        if self._deferred:
            warnings.warn(f"MLflow at {self.tracking_uri} stayed unreachable for {wait_s:g} s: "
                          f"{len(self._deferred)} calls of run {self.run_id} (points, tags, its end) were not sent",
                          stacklevel=2)


def run_url(tracking_uri: str, experiment: str, run_id: str) -> str:
    """Where to open a run: its page on an HTTP tracking server, else its id in the store."""
    if tracking_uri.startswith(("http://", "https://")):
        try:
            exp = client(tracking_uri).get_experiment_by_name(experiment)
        except MlflowException:
            exp = None
        if exp is not None:
            return f"{redact_text(tracking_uri.rstrip('/'))}/#/experiments/{exp.experiment_id}/runs/{run_id}"
    return f"{run_id} in {redact_text(tracking_uri)}"


def mlflow_ui_hint(tracking_uri: str) -> str:
    """How to open the runs: the venv's own ``mlflow`` (named by path, so it works outside an
    activated venv) on a local store, with the line for a remote machine."""
    if tracking_uri.startswith("sqlite:///"):
        exe = Path(sys.executable).parent / "mlflow"
        try:
            exe = exe.relative_to(Path.cwd())
        except ValueError:
            pass
        return (f"{exe if exe.exists() else 'mlflow'} ui --backend-store-uri {tracking_uri}   # then open "
                "http://127.0.0.1:5000 (on a remote machine: ssh -L 5000:127.0.0.1:5000 HOST first)")
    return f"open {redact_text(tracking_uri)} in a browser"
