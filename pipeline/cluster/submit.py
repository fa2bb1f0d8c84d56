"""Submit pipeline jobs to a Ray cluster through the Ray Jobs API (``JobSubmissionClient``).

``dasp submit KIND --address http://HEAD:8265 --config X.yaml [key=value ...]`` does, in order:

1. **Validates the config locally**, with the same pydantic model the job will use, so that a
   typo fails here and never creates a job (nor starts a cluster's autoscaler).
2. **Lets Ray package the project** as the job's ``working_dir``: the project directory itself,
   with ``DEFAULT_EXCLUDES`` as the runtime env's ``excludes`` (gitignore syntax); Ray skips what
   any ``.gitignore`` in it ignores, zips the rest in a temporary folder and uploads it. A
   config inside the package is used in place; one from elsewhere is copied to
   ``.dasp_submit/<name>.yaml`` of a temporary folder that mirrors the project with symlinks
   (Ray follows them), which is then the working dir. The user's checkout is never written to.
   Before that, in a git checkout, ``git ls-files`` (git's matcher, same rules) lists what Ray
   will take, to refuse a package over the Jobs API's 100 MiB upload limit naming its largest
   files, and to tell whether the config is in it. Ray puts the working dir first on
   ``PYTHONPATH``, so the uploaded ``dasp``/``pipeline`` code wins over an installed copy.
3. **Builds the runtime env**: the working dir and its excludes, optionally pip requirements
   (``--pip``) or a container image (``--image``), and env vars for the MLflow URI and the S3
   endpoint *only*.
4. **Submits** the kind's entry script (:mod:`pipeline.cluster.kinds`), ``python jobs/<script>.py
   --config <that path> [overrides]``, and returns the job id; ``follow`` streams the logs until the job ends.

Credentials never travel in the runtime env: the Jobs API stores the runtime env in clear text
(the dashboard shows it to anyone who can reach port 8265). ``dasp submit`` refuses env vars
outside ``ALLOWED_ENV``, refuses anything that looks like a secret, and refuses URLs that carry
a password (``http://user:pass@host``), in the env and anywhere in the validated config. The
cluster supplies its own credentials instead: an EC2 instance profile (``infra/aws``) or IRSA /
workload identity (``infra/kuberay``) for S3, and env vars from Kubernetes Secrets
(``MLFLOW_TRACKING_USERNAME``/``MLFLOW_TRACKING_PASSWORD``) on the Ray pods for MLflow. See
``infra/README.md``.
"""

from __future__ import annotations

import asyncio
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Iterable
from urllib.parse import urlsplit

from pipeline.cluster import kinds

LOCATION_OPTIONS = ("--out", "--checkpoint", "--data")

# Never uploaded, whether or not .gitignore lists them: the runtime env's ``excludes``, in
# gitignore syntax relative to the project root (a pattern without a slash matches at any depth).
DEFAULT_EXCLUDES: tuple[str, ...] = (
    ".git",
    ".venv",
    "venv",
    "__pycache__",
    "*.pyc",
    ".pytest_cache",
    ".ruff_cache",
    "*.egg-info",
    "mlruns",
    "mlartifacts",
    "mlflow.db",
    "demo_runs",
    "data/demo_runs",
    "runs",
    "benchmarks/results",
    "infra/mlflow/.env",
    ".env",
)

# The only env vars `dasp submit` puts in a runtime env: where MLflow and S3 are, never who.
ALLOWED_ENV: tuple[str, ...] = ("MLFLOW_TRACKING_URI", "AWS_ENDPOINT_URL", "MLFLOW_S3_ENDPOINT_URL")

# Name fragments of credentials; such env vars are refused with a pointer to the docs.
_SECRET_MARKERS = ("SECRET", "PASSWORD", "PASSWD", "TOKEN", "ACCESS_KEY", "SESSION", "CREDENTIAL",
                   "PRIVATE", "API_KEY", "AUTH")

TERMINAL_STATUSES = ("SUCCEEDED", "FAILED", "STOPPED")
CONFIG_DIR_IN_PACKAGE = ".dasp_submit"
# The Jobs API's dashboard takes request bodies up to 100 MiB (Ray's DASHBOARD_CLIENT_MAX_SIZE;
# an upload over it fails with HTTP 413), and Ray's zip is stored uncompressed: so the files
# may total 100 MiB at most. Warn well before that.
MAX_PACKAGE_BYTES = 100 * 2**20
WARN_PACKAGE_BYTES = 25 * 2**20
PACKAGE_SIZE_HELP = "put data on object storage, or gitignore it (or add it to DEFAULT_EXCLUDES)"

CREDENTIALS_HELP = (
    "credentials are never sent in a job's runtime env (the Jobs API shows it in clear text). "
    "Give the cluster its own: an instance profile or IRSA for S3, and env vars from a "
    "Kubernetes Secret for MLflow (see infra/README.md, 'Credentials')."
)


class SubmitError(RuntimeError):
    """A submission refused before anything reached the cluster (the message says why)."""


def project_root() -> Path:
    """The project checkout this module belongs to (the folder holding ``jobs/``)."""
    return Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- validation


@dataclass
class Validation:
    """What local validation found: the validated model (None when skipped) and warnings."""

    config: Any = None
    warnings: list[str] = field(default_factory=list)


def validate_config(kind: str, config_path: str | os.PathLike, overrides: list[str]) -> Validation:
    """Validate the config file plus overrides with the model the job ``kind`` uses (its
    loader in :mod:`pipeline.cluster.kinds`). Raises ``pipeline.config.ConfigError`` (or
    ``pipeline.overrides.OverrideError``) with the field's path when the config is wrong."""
    result = Validation()
    result.config = _submittable(kind).load(config_path, overrides)
    if result.config is not None:
        try:
            dumped = result.config.model_dump(mode="json")
        except AttributeError:  # a loader that returns a plain dict
            dumped = result.config
        for path, value in _iter_strings(dumped):
            _refuse_url_credentials(value, f"config field {path}")
    return result


def with_tracking_uri(kind: str, config_path: str | os.PathLike, overrides: list[str], uri: str) -> list[str]:
    """``overrides`` plus the one that sets the job's MLflow tracking URI to ``uri`` (``dasp submit
    --mlflow-uri``), whatever its config file says: ``tracking.tracking_uri`` of a job config,
    ``job.tracking.tracking_uri`` of a search's. A kind without MLflow gets none."""
    config = validate_config(kind, config_path, overrides).config
    if hasattr(config, "tracking"):
        key = "tracking.tracking_uri"
    elif isinstance(getattr(config, "job", None), dict):
        key = "job.tracking.tracking_uri"
    else:
        return list(overrides)
    return [*overrides, f"{key}={uri}"]


def _iter_strings(node: Any, prefix: str = "") -> Iterable[tuple[str, str]]:
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _iter_strings(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(node, (list, tuple)):
        for i, v in enumerate(node):
            yield from _iter_strings(v, f"{prefix}[{i}]")
    elif isinstance(node, str):
        yield prefix, node


def _refuse_url_credentials(value: str, where: str) -> None:
    if "://" not in value:
        return
    try:
        parts = urlsplit(value)
    except ValueError:
        return
    if parts.password:
        raise SubmitError(f"{where} holds a URL with a password; {CREDENTIALS_HELP}")


# --------------------------------------------------------------------------- runtime env


def check_env(env: dict[str, str]) -> dict[str, str]:
    """The env vars a runtime env may carry; raises SubmitError for anything else."""
    out = {}
    for key, value in env.items():
        upper = key.upper()
        if key not in ALLOWED_ENV:
            if any(m in upper for m in _SECRET_MARKERS):
                raise SubmitError(f"env var {key} looks like a credential: {CREDENTIALS_HELP}")
            raise SubmitError(
                f"env var {key} is not allowed in a job's runtime env; allowed: "
                f"{', '.join(ALLOWED_ENV)} (configure everything else in the job config)"
            )
        _refuse_url_credentials(value, f"env var {key}")
        out[key] = value
    return out


def read_pip_requirements(items: list[str], base: Path | None = None) -> list[str]:
    """``--pip`` values: a requirements file (one requirement a line) or a requirement itself."""
    packages: list[str] = []
    for item in items:
        path = Path(item)
        if not path.is_absolute() and base is not None and not path.exists():
            path = base / item
        if path.is_file():
            for line in path.read_text().splitlines():
                line = line.split("#", 1)[0].strip()
                if line:
                    packages.append(line)
        else:
            packages.append(item)
    for p in packages:
        _refuse_url_credentials(p, "pip requirement")
    return packages


def build_runtime_env(
    working_dir: str,
    env: dict[str, str] | None = None,
    pip: list[str] | None = None,
    image: str | None = None,
    excludes: Iterable[str] = DEFAULT_EXCLUDES,
) -> dict[str, Any]:
    """The runtime env of a job: working dir and its excludes, env vars (checked), and pip or
    an image.

    With neither ``pip`` nor ``image`` the job runs in the cluster's own Python environment,
    which the project image (``infra/docker/Dockerfile``) provides. ``image`` sets Ray's
    ``image_uri`` (each worker runs in that container; the nodes need podman).
    """
    if pip and image:
        raise SubmitError("give either pip requirements or an image, not both")
    runtime_env: dict[str, Any] = {"working_dir": working_dir, "excludes": list(excludes)}
    env = check_env(env or {})
    if env:
        runtime_env["env_vars"] = env
    if pip:
        runtime_env["pip"] = {"packages": list(pip), "pip_check": False}
    if image:
        runtime_env["image_uri"] = image
    return runtime_env


def package_files(root: Path, excludes: Iterable[str] = DEFAULT_EXCLUDES) -> list[str] | None:
    """What Ray will upload from ``root``, as git sees it: tracked and untracked files that
    neither a ``.gitignore`` nor ``excludes`` ignores. Git does the matching (``-x`` takes the
    same gitignore syntax as Ray's ``excludes``); tracked files that those ignore are dropped, as
    Ray drops them. None where ``root`` is not the top of a git checkout or git is missing.

    Only for the size check and for where the config is: Ray's own packaging decides what is
    uploaded (it also reads ``.rayignore`` files, which git does not; git also reads
    ``.git/info/exclude`` and the global excludes file, which Ray does not).
    """
    if not (root / ".git").exists() or not shutil.which("git"):
        return None
    rules = [arg for pattern in excludes for arg in ("-x", pattern)]
    if os.environ.get("RAY_RUNTIME_ENV_IGNORE_GITIGNORE", "0") != "1":  # read as Ray reads it
        rules.append("--exclude-standard")
    listed: list[set[str]] = []
    # All tracked files plus the untracked ones not ignored; then the tracked ones ignored.
    for which in ("-co", "-ci") if rules else ("-co",):
        # safe.directory: a checkout owned by another user (root in a container) is still listed.
        proc = subprocess.run(["git", "-c", f"safe.directory={root.resolve()}", "-C", str(root), "ls-files", "-z",
                               which, *rules],
                              capture_output=True)
        if proc.returncode != 0:
            return None
        listed.append({os.fsdecode(f) for f in proc.stdout.split(b"\0") if f})
    kept = listed[0] - (listed[1] if len(listed) > 1 else set())
    return sorted(f for f in kept if (root / f).is_file())


def check_package_size(root: Path, files: list[str]) -> list[str]:
    """Refuse a working dir over ``MAX_PACKAGE_BYTES``, naming its largest files; returns a
    warning above ``WARN_PACKAGE_BYTES``."""
    sizes = {f: (root / f).stat().st_size for f in files}
    total = sum(sizes.values())
    if total > MAX_PACKAGE_BYTES:
        biggest = sorted(sizes, key=sizes.__getitem__, reverse=True)[:5]
        raise SubmitError(
            f"the working dir would be {total / 2**20:.0f} MiB (the Jobs API takes "
            f"{MAX_PACKAGE_BYTES / 2**20:.0f} MiB); largest files: {', '.join(biggest)}: "
            f"{PACKAGE_SIZE_HELP}"
        )
    if total > WARN_PACKAGE_BYTES:
        return [f"uploading a {total / 2**20:.0f} MiB working dir"]
    return []


def config_in_package(
    root: Path, config_path: str | os.PathLike, files: list[str] | None
) -> str:
    """Where the job finds its config: the file's own place when the package holds it (so
    that paths relative to it, like a search's ``base``, still resolve), else a copy under
    ``.dasp_submit/``. ``files`` is :func:`package_files`; None trusts any file under ``root``."""
    path = Path(config_path).resolve()
    try:
        rel = path.relative_to(root.resolve()).as_posix()
    except ValueError:
        rel = None
    if rel is not None and (files is None or rel in files):
        return rel
    return f"{CONFIG_DIR_IN_PACKAGE}/{path.stem}.yaml"


def stage_working_dir(
    root: Path, config_path: str | os.PathLike, config_arc: str, staging: Path
) -> Path:
    """The folder Ray packages: ``root`` itself when the config is in it; else ``staging``,
    filled with a symlink to each entry of ``root`` and a copy of the config at ``config_arc``.
    Ray follows the symlinks, and paths relative to ``staging`` are those relative to ``root``,
    so its ``.gitignore`` files and the ``excludes`` apply as they would to ``root``."""
    if not config_arc.startswith(CONFIG_DIR_IN_PACKAGE + "/"):
        return root
    for entry in root.iterdir():
        if entry.name != CONFIG_DIR_IN_PACKAGE:
            (staging / entry.name).symlink_to(entry.resolve())
    (staging / config_arc).parent.mkdir(parents=True)
    shutil.copyfile(config_path, staging / config_arc)
    return staging


def entry_arguments(kind: str, options: dict[str, str | None]) -> tuple[list[str], list[str]]:
    """The entry point's own options (``--out`` of data, ``--checkpoint``/``--data`` of eval),
    checked against the kind's ``entry_options``; returns (arguments, warnings)."""
    allowed = _submittable(kind).entry_options
    args: list[str] = []
    notes: list[str] = []
    for flag, value in options.items():
        if value is None:
            continue
        if flag not in allowed:
            raise SubmitError(f"{flag} does not apply to {kind} jobs")
        _refuse_url_credentials(value, flag)
        if flag in LOCATION_OPTIONS and "://" not in value:
            notes.append(f"{flag} {value} is a local path: it is read or written on the cluster's "
                         "node, relative to the job's temporary working dir")
        args += [flag, value]
    missing = [f for f, required in allowed.items() if required and options.get(f) is None]
    if missing:
        raise SubmitError(f"{kind} jobs need {' and '.join(missing)}")
    return args, notes


def build_entrypoint(kind: str, config_arc: str, overrides: list[str], extra_args: list[str]) -> str:
    """``python <entry script> --config <config inside the working dir> [extra] [preset] [overrides]``;
    a training stage's kind (day, dasp, night_baseline) presets ``stage=``."""
    job_kind = _submittable(kind)
    preset = [f"{key}={value}" for key, value in job_kind.preset.items()]
    return shlex.join(["python", job_kind.entry, "--config", config_arc, *extra_args, *preset, *overrides])


def _submittable(kind: str):
    job_kind = kinds.submittable().get(kind)
    if job_kind is None:
        raise SubmitError(f"unknown job kind {kind!r}; expected one of {', '.join(kinds.submittable())}")
    return job_kind


# --------------------------------------------------------------------------- the client


def client(address: str | None):
    """A ``JobSubmissionClient`` for the dashboard ``address`` (default: ``$RAY_ADDRESS``)."""
    from ray.job_submission import JobSubmissionClient

    address = address or os.environ.get("RAY_API_SERVER_ADDRESS") or os.environ.get("RAY_ADDRESS")
    if not address:
        raise SubmitError("no cluster address: pass --address http://HEAD:8265 or set RAY_ADDRESS")
    return JobSubmissionClient(address)


@dataclass
class Submission:
    job_id: str
    entrypoint: str
    runtime_env: dict[str, Any]
    warnings: list[str]


@dataclass(frozen=True)
class JobOptions:
    """How a submitted job runs on the cluster: extra environment variables, pip packages (a
    requirements file or names), a container image, the submission id (default: made from
    the kind and the time) and the entrypoint's own CPUs and GPUs."""

    env: dict[str, str] | None = None
    pip: list[str] | None = None
    image: str | None = None
    submission_id: str | None = None
    entrypoint_num_cpus: float | None = None
    entrypoint_num_gpus: float | None = None


def submit(kind: str, address: str | None, config_path: str | os.PathLike, overrides: list[str] | None = None, *,
           entry_options: dict[str, str | None] | None = None, options: JobOptions = JobOptions(),
           root: Path | None = None, job_client=None) -> Submission:
    """Validate locally, package, and submit one job; returns its id (nothing is submitted
    when validation or the credential checks fail)."""
    env, pip = options.env, options.pip
    overrides = list(overrides or [])
    root = Path(root or project_root())
    entry = _submittable(kind).entry
    if not (root / entry).is_file():
        raise SubmitError(f"{entry} does not exist in {root.name}/: cannot submit {kind}")
    extra_args, notes = entry_arguments(kind, entry_options or {})
    validation = validate_config(kind, config_path, overrides)
    notes += validation.warnings
    tracking = getattr(getattr(validation.config, "tracking", None), "tracking_uri", None)
    if tracking and tracking.startswith("sqlite:") and not (env or {}).get("MLFLOW_TRACKING_URI"):
        notes.append(
            f"tracking.tracking_uri is {tracking}: on a cluster, point it at the shared MLflow "
            "server (override tracking.tracking_uri=http://...)"
        )
    files = package_files(root)
    config_arc = config_in_package(root, config_path, files)
    if kind == "tune":
        from pipeline.config import load_yaml

        base = load_yaml(config_path).get("base")
        if base and "://" not in str(base) and not os.path.isabs(base) and config_arc.startswith(
            CONFIG_DIR_IN_PACKAGE + "/"
        ):
            raise SubmitError(
                f"{config_path} names base: {base} relative to itself but lies outside the "
                "project: put both in jobs/configs/, or give base as an s3:// URL"
            )
    if files is not None:
        notes += check_package_size(root, files)
    packages = read_pip_requirements(pip, base=Path.cwd()) if pip else None

    job_client = job_client or client(address)
    submission_id = options.submission_id or (
        f"dasp-{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"
    )
    entrypoint = build_entrypoint(kind, config_arc, overrides, extra_args)
    with tempfile.TemporaryDirectory(prefix="dasp_submit_") as staging:
        wd = stage_working_dir(root, config_path, config_arc, Path(staging))
        runtime_env = build_runtime_env(str(wd), env=env, pip=packages, image=options.image)
        # Ray packages and uploads the working dir inside submit_job (nothing is submitted when
        # the upload fails), so the staging folder may go once it returns.
        try:
            job_id = job_client.submit_job(
                entrypoint=entrypoint,
                runtime_env=runtime_env,
                submission_id=submission_id,
                metadata={"dasp_kind": kind, "dasp_config": Path(config_path).name},
                entrypoint_num_cpus=options.entrypoint_num_cpus,
                entrypoint_num_gpus=options.entrypoint_num_gpus,
            )
        except RuntimeError as err:  # Ray's upload refused, when the size check could not run
            if "status code 413" in str(err) or "exceeds the maximum size" in str(err):
                raise SubmitError(f"Ray refused to upload the working dir ({err}): "
                                  f"{PACKAGE_SIZE_HELP}") from err
            raise
    shown_env = {k: v for k, v in runtime_env.items() if k not in ("working_dir", "excludes")}
    return Submission(job_id=job_id, entrypoint=entrypoint, runtime_env=shown_env, warnings=notes)


def follow(job_client, job_id: str, out: IO[str] | None = None, poll_s: float = 1.0,
           timeout_s: float | None = None) -> str:
    """Stream a job's logs to ``out`` until it ends; returns the final status name."""
    out = out or sys.stdout

    async def _tail():
        async for chunk in job_client.tail_job_logs(job_id):
            out.write(chunk)
            out.flush()

    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    try:
        asyncio.run(asyncio.wait_for(_tail(), timeout_s) if timeout_s else _tail())
    except asyncio.TimeoutError:
        pass
    return wait_for_status(job_client, job_id, TERMINAL_STATUSES, poll_s=poll_s,
                           timeout_s=None if deadline is None else max(0.0, deadline - time.monotonic()))


def status_name(status) -> str:
    return getattr(status, "value", str(status))


def wait_for_status(job_client, job_id: str, statuses: Iterable[str], poll_s: float = 1.0,
                    timeout_s: float | None = None) -> str:
    """Poll until the job's status is one of ``statuses``; returns the status name (the last
    one seen when ``timeout_s`` runs out)."""
    statuses = tuple(statuses)
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        name = status_name(job_client.get_job_status(job_id))
        if name in statuses or (deadline is not None and time.monotonic() >= deadline):
            return name
        time.sleep(poll_s)
