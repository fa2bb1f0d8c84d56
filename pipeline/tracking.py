"""MLflow tracking: run creation in the driver, logging from rank 0, redacted params.

Default store: ``sqlite:///`` in the working folder, artifacts next to it (MLflow 3.18 refuses
the file store). Remote servers and S3 artifact stores work through the usual MLflow env vars.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path
from typing import Any

SECRET_PATTERN = re.compile(r"(secret|password|token|credential|access_key|api_key|auth)", re.I)
REDACTED = "***"


def redact(params: dict[str, Any]) -> dict[str, Any]:
    """Replace the value of every key that looks like a credential, and credentials in URLs."""
    out = {}
    for k, v in params.items():
        if SECRET_PATTERN.search(k):
            out[k] = REDACTED
        elif isinstance(v, str):
            out[k] = re.sub(r"://[^/@:]+:[^/@]+@", "://" + REDACTED + "@", v)
        else:
            out[k] = v
    return out


def git_commit() -> str:
    try:
        root = Path(__file__).resolve().parents[1]
        return subprocess.check_output(
            ["git", "rev-parse", "HEAD"], cwd=root, stderr=subprocess.DEVNULL, text=True
        ).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _artifact_root_for(tracking_uri: str) -> str | None:
    """Artifacts next to a local sqlite db, so one folder holds a whole demo."""
    if tracking_uri.startswith("sqlite:///"):
        db = Path(tracking_uri[len("sqlite:///") :])
        return (db.parent / "mlartifacts").resolve().as_uri()
    return None


def setup(tracking_uri: str, experiment: str, artifact_location: str | None = None) -> str:
    """Create the store and the experiment (driver side). Returns the experiment id."""
    import mlflow

    if tracking_uri.startswith("sqlite:///"):
        Path(tracking_uri[len("sqlite:///") :]).parent.mkdir(parents=True, exist_ok=True)
    mlflow.set_tracking_uri(tracking_uri)
    client = mlflow.MlflowClient(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is not None:
        return exp.experiment_id
    location = artifact_location or _artifact_root_for(tracking_uri)
    return client.create_experiment(experiment, artifact_location=location)


def find_run(tracking_uri: str, experiment_id: str, run_key: str) -> str | None:
    """The run that an earlier attempt of the same job created (tag ``dasp.run_key``)."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    runs = client.search_runs(
        [experiment_id], filter_string=f"tags.`dasp.run_key` = '{run_key}'", max_results=1
    )
    return runs[0].info.run_id if runs else None


def start_run(
    tracking_uri: str,
    experiment_id: str,
    run_name: str,
    run_key: str,
    params: dict[str, Any],
    tags: dict[str, str],
    resume: bool = True,
    parent_run_id: str | None = None,
) -> str:
    """Create (or, on resume, reuse) the run in the driver and return its id."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    if resume:
        existing = find_run(tracking_uri, experiment_id, run_key)
        if existing:
            client.set_terminated(existing, status="RUNNING")
            return existing
    all_tags = {"dasp.run_key": run_key, "git_commit": git_commit(), **tags}
    if parent_run_id:
        all_tags["mlflow.parentRunId"] = parent_run_id
    run = client.create_run(experiment_id, run_name=run_name, tags=all_tags)
    log_params(tracking_uri, run.info.run_id, params)
    return run.info.run_id


def log_params(tracking_uri: str, run_id: str, params: dict[str, Any]) -> None:
    import mlflow
    from mlflow.entities import Param

    client = mlflow.MlflowClient(tracking_uri)
    items = [Param(k, str(v)[:6000]) for k, v in redact(params).items()]
    for i in range(0, len(items), 100):
        client.log_batch(run_id, params=items[i : i + 100])


class RunLogger:
    """Rank-0 logger bound to one run. Metric points are buffered and flushed at checkpoints,
    so that after a restart from a checkpoint no step is logged twice."""

    def __init__(self, tracking_uri: str, run_id: str, enabled: bool = True):
        self.tracking_uri = tracking_uri
        self.run_id = run_id
        self.enabled = enabled
        self._pending: list = []
        if enabled:
            import mlflow

            self.client = mlflow.MlflowClient(tracking_uri)

    def metrics(self, values: dict[str, float], step: int) -> None:
        if not self.enabled:
            return
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self._pending.extend(Metric(k, float(v), now, step) for k, v in values.items())

    def flush(self) -> None:
        if not self.enabled or not self._pending:
            return
        for i in range(0, len(self._pending), 500):
            self.client.log_batch(self.run_id, metrics=self._pending[i : i + 500])
        self._pending = []

    def discard(self) -> None:
        self._pending = []

    def image(self, image, artifact_file: str) -> None:
        if self.enabled:
            self.client.log_image(self.run_id, image, artifact_file=artifact_file)

    def text(self, text: str, artifact_file: str) -> None:
        if self.enabled:
            self.client.log_text(self.run_id, text, artifact_file)

    def artifact(self, local_path: str, artifact_path: str | None = None) -> None:
        if self.enabled:
            self.client.log_artifact(self.run_id, local_path, artifact_path)

    def tag(self, key: str, value: str) -> None:
        if self.enabled:
            self.client.set_tag(self.run_id, key, value)

    def finish(self, status: str = "FINISHED") -> None:
        if self.enabled:
            self.flush()
            self.client.set_terminated(self.run_id, status=status)


def mlflow_ui_hint(tracking_uri: str) -> str:
    if tracking_uri.startswith("sqlite:///"):
        return f"mlflow ui --backend-store-uri {tracking_uri}   # then open http://127.0.0.1:5000"
    return f"open {tracking_uri} in a browser"


def env_for_workers() -> dict[str, str]:
    """Non-secret env that workers need to reach the same stores."""
    keys = ["MLFLOW_TRACKING_URI", "MLFLOW_S3_ENDPOINT_URL", "AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3",
            "AWS_DEFAULT_REGION", "AWS_REGION"]
    return {k: os.environ[k] for k in keys if k in os.environ}


def local_ray_kwargs(address: str | None) -> dict:
    """``ray.init`` options for a local Ray: the dashboard on loopback. Ray's State API lives
    in the dashboard; without it Train's placement-group cleaner cannot query the controller
    and trials stopped by ASHA keep their CPUs (docs/DESIGN.md)."""
    return {} if address else {"include_dashboard": True, "dashboard_host": "127.0.0.1"}
