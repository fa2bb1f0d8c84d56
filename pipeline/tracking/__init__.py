"""The tracking layer: MLflow only, and the one place that imports it.

``runs`` (the run's lifecycle, ``tracking.run(...)``, the logger, models), ``errors`` (what the
CLI catches without importing MLflow) and ``redact`` (the credential filter). Used as one face::

    from pipeline import tracking
    with tracking.run(uri, experiment, tracking.RunSpec(name, key)) as logger: ...
"""

# Where each public name lives; imported on first use (PEP 562), as pipeline.shards does, so that
# catching a TrackingError (the CLI) or redacting a string imports no MLflow.
_HOME = {
    "ModelNotFound": "pipeline.tracking.errors",
    "PREFLIGHT_RETRIES": "pipeline.tracking.runs",
    "RunLogger": "pipeline.tracking.runs",
    "RunSpec": "pipeline.tracking.runs",
    "TrackingError": "pipeline.tracking.errors",
    "check_artifact_store": "pipeline.tracking.runs",
    "client": "pipeline.tracking.runs",
    "download_model": "pipeline.tracking.runs",
    "find_run": "pipeline.tracking.runs",
    "git_commit": "pipeline.tracking.runs",
    "log_datasets": "pipeline.tracking.runs",
    "log_params": "pipeline.tracking.runs",
    "log_pytorch_model": "pipeline.tracking.runs",
    "mlflow_ui_hint": "pipeline.tracking.runs",
    "refusal": "pipeline.tracking.runs",
    "refusals_named": "pipeline.tracking.runs",
    "run": "pipeline.tracking.runs",
    "run_url": "pipeline.tracking.runs",
    "setup": "pipeline.tracking.runs",
    "source_tags": "pipeline.tracking.runs",
    "start_run": "pipeline.tracking.runs",
    "system_metrics": "pipeline.tracking.runs",
}

__all__ = sorted(_HOME)  # one listing: the table above


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module 'pipeline.tracking' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_HOME[name]), name)
    globals()[name] = value  # found once: later lookups are plain attributes
    return value
