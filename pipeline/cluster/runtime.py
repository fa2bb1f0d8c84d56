"""Ray start-up, one home: every job that starts Ray (train, tune, teacher, converters) calls
:func:`start_ray`, and hands Ray's storage layer a filesystem with :func:`ray_storage`."""

from __future__ import annotations

import logging
import os
import sys

import pyarrow.fs as pafs

from pipeline import storage

WORKER_ENV_KEYS = ("MLFLOW_TRACKING_URI", "MLFLOW_S3_ENDPOINT_URL", "AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3",
                   "AWS_DEFAULT_REGION", "AWS_REGION")


# Ray 2.61's Train workers print every line twice: the patch that sends print() to Train's
# logger also tees to sys.stdout whenever it is not sys.__stdout__, and Ray's own worker
# always wraps it (ray._private.utils.Unbuffered). With the patch off, a worker's print
# reaches the driver and the worker's .out log once. A value set in the environment wins.
WORKER_ENV_DEFAULTS = {"RAY_TRAIN_ENABLE_PRINT_PATCH": "0"}

# MLflow's own console settings, for every dasp process and worker (a value the user set wins):
# its INFO lines ("Started monitoring system metrics", "Creating initial MLflow database
# tables") say nothing a dasp line does not, and its artifact-download bar redraws with \r.
MLFLOW_CONSOLE_DEFAULTS = {"MLFLOW_LOGGING_LEVEL": "WARNING", "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR": "false"}


# A Ray that dasp starts on this machine: one node, never drained, so Ray Train's preemption
# watcher has nothing to watch, and its actor's start logs an alarming core_worker error line
# ("PreemptionWatcher ... has constructor arguments in the object store") at every stage.
LOCAL_RAY_ENV = {"RAY_TRAIN_ENABLE_PREEMPTION_WATCHER": "0"}

# The logger of ray.init's "Started a local Ray instance. View the dashboard at ..." line.
RAY_STARTUP_LOGGER = "ray._private.worker"

# Ray Train 2.61's INFO lines that repeat at every report or stage start and say nothing a
# dasp line does not: "Reporting training result N: TrainingReport(...)" (about 1,000
# characters, from every rank; its logger is named by its file's path), "Checkpoint successfully
# created at ...", "Moving model to device" and "Wrapping provided model in DDP". Warnings pass.
RAY_TRAIN_CHATTER = ("ray.train.v2._internal.execution.context", "ray.train.v2._internal.execution.storage",
                     "ray.train._internal.storage", "ray.train.v2.torch.train_loop_utils",
                     "ray.train.torch.train_loop_utils")


def quiet_ray_train_logs() -> None:
    """Raise Ray Train's chatty loggers (:data:`RAY_TRAIN_CHATTER`) to WARNING in this process."""
    import importlib.util
    import logging

    for module in RAY_TRAIN_CHATTER:
        logging.getLogger(module).setLevel(logging.WARNING)
        spec = importlib.util.find_spec(module)
        if spec is not None and spec.origin:  # the loggers created as getLogger(__file__)
            logging.getLogger(spec.origin).setLevel(logging.WARNING)


def starts_a_local_ray() -> bool:
    """Whether ``ray.init()`` without an address starts a Ray here, rather than joining one
    named by RAY_ADDRESS or left by `ray start` (Ray's own resolution; private, so any error
    reads as "it joins one", which leaves Ray's defaults in place)."""
    if os.environ.get("RAY_ADDRESS"):
        return False
    try:
        from ray._private.services import canonicalize_bootstrap_address

        return canonicalize_bootstrap_address(None) is None
    except Exception:  # noqa: BLE001 - e.g. several `ray start` clusters: ray.init decides
        return False


_STARTED_LOCAL = False  # whether start_ray started this process's Ray as a local one


def on_a_local_ray() -> bool:
    """Whether this process's Ray is a local one that :func:`start_ray` started (not a cluster
    joined, nor a Ray someone else started)."""
    return _STARTED_LOCAL


def free_port() -> int:
    """A TCP port free on loopback now (the OS's pick); a caller binds it soon after."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def quiet_libraries() -> None:
    """Apply :data:`MLFLOW_CONSOLE_DEFAULTS` to this process; before MLflow is imported, which
    reads them at import."""
    for key, value in MLFLOW_CONSOLE_DEFAULTS.items():
        os.environ.setdefault(key, value)


def console_env() -> dict[str, str]:
    """Settings for a driver whose stdout is not a terminal (a log file, CI): no ANSI colour in
    Ray's worker prefixes, and Ray Data's progress bars off (they redraw with \r)."""
    if os.isatty(1):
        return {}
    return {"RAY_COLOR_PREFIX": "0", "RAY_DATA_DISABLE_PROGRESS_BARS": "1"}


def worker_env() -> dict[str, str]:
    """The non-secret environment workers need to reach the same stores, and Ray Train's
    print setting (:data:`WORKER_ENV_DEFAULTS`). Credentials are left to each node's own AWS
    chain, so they never travel in a runtime_env."""
    defaults = {**WORKER_ENV_DEFAULTS, **MLFLOW_CONSOLE_DEFAULTS}
    keys = (*WORKER_ENV_KEYS, *defaults)
    return {**defaults, **{k: os.environ[k] for k in keys if k in os.environ}}


def start_ray(address: str | None = None, *, num_cpus: int | None = None, dashboard: bool = True,
              quiet: bool = False) -> bool:
    """Connect to the cluster at ``address``, or start a local Ray; a no-op when Ray is up.

    A local Ray gets its dashboard on loopback (``dashboard=True``): Ray's State API lives
    there, and without it Train's placement-group cleaner cannot query the controller, so
    trials stopped by ASHA keep their CPUs. ``quiet`` keeps workers' logs off the driver.
    Returns whether this call started Ray, so a caller that did can shut it down.
    """
    import ray

    if ray.is_initialized():
        return False
    for key, value in console_env().items():
        os.environ.setdefault(key, value)  # read by Ray's log monitor as it starts, and by Ray Data's import
    if console_env() and "ray.data" in sys.modules:  # imported already: its default is read
        sys.modules["ray.data"].DataContext.get_current().enable_progress_bars = False
    env = worker_env()
    kwargs: dict = {"runtime_env": {"env_vars": env}}
    local = not address and starts_a_local_ray()
    if local:
        env.update({k: os.environ.get(k, v) for k, v in LOCAL_RAY_ENV.items()})
    if not address:
        kwargs["include_dashboard"] = dashboard
        if dashboard:
            kwargs["dashboard_host"] = "127.0.0.1"
        if dashboard and local:
            # With another local Ray on the machine (a search beside a training), Train's
            # placement-group cleaner cannot tell which State API is its own ("Found multiple
            # active Ray instances") unless its environment names it: pick the port first.
            kwargs["dashboard_port"] = free_port()
            env["RAY_API_SERVER_ADDRESS"] = f"http://127.0.0.1:{kwargs['dashboard_port']}"
        if num_cpus is not None:
            kwargs["num_cpus"] = num_cpus
    if quiet:
        kwargs["log_to_driver"] = False
    # Ray's own start-up line carries ANSI colour whatever the output is; dasp prints its own.
    logging.getLogger(RAY_STARTUP_LOGGER).setLevel(logging.WARNING)
    context = ray.init(address=address, **kwargs)
    global _STARTED_LOCAL
    _STARTED_LOCAL = local
    joined = address or os.environ.get("RAY_ADDRESS") or "auto"  # a `ray job submit` driver joins its cluster
    where = "started a local Ray" if local else f"connected to the Ray cluster at {joined}"
    dashboard = f"; dashboard http://{context.dashboard_url}" if getattr(context, "dashboard_url", None) else ""
    print(f"[ray] {where} ({ray.cluster_resources().get('CPU', 0):g} CPUs){dashboard}", flush=True)
    return True


def ray_storage(url: str):
    """``(path, filesystem)`` for Ray's ``RunConfig``: pyarrow ignores AWS_ENDPOINT_URL, so
    s3:// storage gets an explicit ``pyarrow.fs.S3FileSystem`` with the endpoint and region the
    shard readers use (:mod:`pipeline.storage`); anything else passes through."""
    if not url.startswith("s3://"):
        return url, None

    endpoint = storage.s3_endpoint()
    kwargs = {"region": storage.s3_region() or "us-east-1"}
    if endpoint:
        scheme, _, host = endpoint.partition("://")
        kwargs.update(endpoint_override=host, scheme=scheme)
    return url[len("s3://"):], pafs.S3FileSystem(**kwargs)
