"""Credential redaction: everything that leaves for MLflow (params, tags, the note, dataset
sources, texts, a checkpoint's saved job config) or a log line passes through here."""

from __future__ import annotations

import os
import re
from typing import Any

SECRET_PATTERN = re.compile(r"(secret|password|token|credential|access_key|api_key|auth)", re.I)
REDACTED = "***"


URL_CREDENTIALS = re.compile(r"://[^/@:\s]+:[^/@\s]+@")


def redact_text(text: str) -> str:
    """``text`` without credentials: ``user:password@`` in URLs, and the value of every
    environment variable whose name looks like a credential (AWS_SECRET_ACCESS_KEY,
    MLFLOW_TRACKING_PASSWORD, ...) wherever it appears. Everything that leaves for MLflow
    (params, tags, the note, dataset sources, texts) or a log line passes through here."""
    text = URL_CREDENTIALS.sub("://" + REDACTED + "@", str(text))
    for value in secret_values():
        if value in text:
            text = text.replace(value, REDACTED)
    return text


def secret_values() -> list[str]:
    """The values (6 characters or more) of the environment variables named like credentials.

    The names are copied at once (``os.environ``'s iterator lists its keys atomically) and each
    value is read with ``get``: other threads change the environment meanwhile (MLflow's
    telemetry sets and removes ``_MLFLOW_TELEMETRY_SESSION_ID``), and ``os.environ.items()``
    then raised KeyError, which killed a demo's DASP run at its first checkpoint (2026-12-22)."""
    values = (os.environ.get(name) for name in list(os.environ) if SECRET_PATTERN.search(name))
    return [value for value in values if value is not None and len(value) >= 6]


def quiet_credential_urls(tracking_uri: str) -> None:
    """MLflow prints "View run at: <tracking URI>/..." when a run ends, credentials and all:
    for a URI with ``user:password@`` in it, that printing is turned off (the ``dasp``
    commands print the run's link themselves, redacted). Better still, pass MLflow's
    credentials as MLFLOW_TRACKING_USERNAME / MLFLOW_TRACKING_PASSWORD."""
    if URL_CREDENTIALS.search(tracking_uri or ""):
        os.environ["MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT"] = "true"


def redact_tree(value: Any) -> Any:
    """:func:`redact` through nested dicts and lists (a job config saved in a checkpoint)."""
    if isinstance(value, dict):
        return {k: REDACTED if SECRET_PATTERN.search(str(k)) and isinstance(v, str) else redact_tree(v)
                for k, v in value.items()}
    if isinstance(value, list):
        return [redact_tree(v) for v in value]
    return redact_text(value) if isinstance(value, str) else value


def redact(params: dict[str, Any]) -> dict[str, Any]:
    """Replace the value of every key that looks like a credential, and credentials in values."""
    return {k: REDACTED if SECRET_PATTERN.search(k) else redact_text(v) if isinstance(v, str) else v
            for k, v in params.items()}
