"""The tracking errors that ``dasp`` reports as one line (exit 2), apart from
:mod:`pipeline.tracking.runs` so that the CLI can catch them without importing MLflow."""

from __future__ import annotations


class TrackingError(RuntimeError):
    """The tracking server refuses the job (no or wrong credentials, no permission on the
    experiment) or its artifact store refuses writes. The message names the tracking URI
    without credentials; :func:`pipeline.tracking.runs.run` raises it before any run is created."""


class ModelNotFound(TrackingError):
    """A ``models:/`` URI that the registry cannot resolve."""
