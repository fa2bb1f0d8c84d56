"""`dasp submit KIND` and `dasp jobs list|status|logs|stop`: jobs on a Ray cluster.

    dasp submit teacher --address http://HEAD:8265 --config jobs/configs/teacher.yaml \
        --s3-endpoint http://minio:9000 --follow
    dasp submit train --address http://HEAD:8265 --config jobs/configs/robotcar_night.yaml \
        train.num_workers=8 train.use_gpu=true --mlflow-uri http://mlflow:5000
    dasp jobs list   --address http://HEAD:8265
    dasp jobs logs   --address http://HEAD:8265 JOB_ID --follow
    dasp jobs stop   --address http://HEAD:8265 JOB_ID

The address defaults to $RAY_ADDRESS. See pipeline/cluster/submit.py for what is uploaded and why no
credential ever goes into a job's runtime env.
"""

from __future__ import annotations

import sys

from pipeline.cluster import kinds as job_kinds
from pipeline.cluster import submit as sub_mod


def _add_address(p) -> None:
    p.add_argument(
        "--address",
        default=None,
        help="Ray dashboard / Jobs API address, e.g. http://HEAD:8265 (default: $RAY_ADDRESS).",
    )


def _common_submit_options(p) -> None:
    _add_address(p)
    p.add_argument("--config", required=True, help="The job's YAML config (validated locally).")
    p.add_argument("overrides", nargs="*", metavar="key.sub=value", help="Config overrides.")
    p.add_argument("--follow", action="store_true",
                   help="Stream the logs until the job ends; exit 0 only if it SUCCEEDED.")
    deps = p.add_mutually_exclusive_group()
    deps.add_argument("--pip", action="append", default=None, metavar="REQ",
                      help="A requirements file or a requirement to pip-install for the job "
                      "(repeatable). Default: the cluster image's environment.")
    deps.add_argument("--image", default=None,
                      help="Run the job in this container image (Ray image_uri; needs podman "
                      "on the nodes). Default: the cluster image.")
    p.add_argument("--mlflow-uri", default=None,
                   help="The job's MLflow tracking URI, whatever its config says (tracking.tracking_uri, and "
                        "MLFLOW_TRACKING_URI in the job); no credentials in the URL.")
    p.add_argument("--s3-endpoint", default=None,
                   help="Sets AWS_ENDPOINT_URL and MLFLOW_S3_ENDPOINT_URL (S3-compatible stores).")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help=f"Extra env var, one of {', '.join(sub_mod.ALLOWED_ENV)} only.")
    p.add_argument("--submission-id", default=None, help="Job id (default dasp-KIND-TIME-RAND).")
    p.add_argument("--entrypoint-num-cpus", type=float, default=None,
                   help="CPUs reserved for the driver process (default 0).")
    p.add_argument("--entrypoint-num-gpus", type=float, default=None,
                   help="GPUs reserved for the driver process (default 0).")


# Help of the entry scripts' own options (the kinds registry says which kind takes which).
ENTRY_OPTION_HELP = {
    "--out": "The output dataset URL (s3://...).",
    "--checkpoint": "The checkpoint URL.",
    "--data": "The window dataset URL.",
    "--split": "The split scored (default test).",
}


def register(sub) -> None:
    p = sub.add_parser(
        "submit",
        help="Validate a job config locally, then submit the job to a Ray cluster.",
        description="Validate the config, upload the project as the job's working dir, and run "
        "the kind's entry script (jobs/*.py) with --config <file> [overrides] on the cluster.",
        epilog="A study is not one job: `dasp study --config S.yaml runner.kind=submit` submits its rows, "
        "one train and one eval job per row x seed (benchmarks/studies/paper.yaml).",
    )
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    for name, kind in job_kinds.submittable().items():
        k = kinds.add_parser(name, help=kind.summary, description=f"{kind.summary} Runs {kind.entry}.")
        _common_submit_options(k)
        for flag, required in kind.entry_options.items():
            k.add_argument(flag, required=required, default=None, help=ENTRY_OPTION_HELP[flag])
        k.set_defaults(func=run_submit)

    j = sub.add_parser("jobs", help="List, inspect, read logs of, and stop Ray cluster jobs.")
    jsub = j.add_subparsers(dest="jobs_command", metavar="ACTION", required=True)
    lp = jsub.add_parser("list", help="All jobs on the cluster.")
    _add_address(lp)
    lp.set_defaults(func=run_list)
    for name, helptext, func in [
        ("status", "A job's status and message.", run_status),
        ("logs", "A job's logs.", run_logs),
        ("stop", "Stop a running job.", run_stop),
    ]:
        q = jsub.add_parser(name, help=helptext)
        q.add_argument("job_id", metavar="JOB_ID")
        _add_address(q)
        if name == "logs":
            q.add_argument("--follow", action="store_true", help="Stream until the job ends.")
        if name == "stop":
            q.add_argument("--no-wait", action="store_true",
                           help="Return at once instead of waiting for a terminal status.")
        q.set_defaults(func=func)


def _parse_env(items: list[str]) -> dict[str, str]:
    env = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise sub_mod.SubmitError(f"--env {item!r} is not KEY=VALUE")
        env[key] = value
    return env


def _fail(msg: str, code: int = 2) -> int:
    print(f"dasp: error: {msg}", file=sys.stderr)
    return code


def _exit_code(status: str) -> int:
    return 0 if status == "SUCCEEDED" else 1


def run_submit(args) -> int:
    from pipeline.config import ConfigError
    from pipeline.overrides import OverrideError

    try:
        env = _parse_env(args.env)
        if args.mlflow_uri:
            env["MLFLOW_TRACKING_URI"] = args.mlflow_uri
        if args.s3_endpoint:
            env["AWS_ENDPOINT_URL"] = args.s3_endpoint
            env["MLFLOW_S3_ENDPOINT_URL"] = args.s3_endpoint
        overrides = args.overrides
        if args.mlflow_uri:  # the job's tracking URI, whatever its config file says
            overrides = sub_mod.with_tracking_uri(args.kind, args.config, overrides, args.mlflow_uri)
        result = sub_mod.submit(
            args.kind,
            args.address,
            args.config,
            overrides,
            entry_options={flag: getattr(args, flag.lstrip("-"), None)
                           for flag in job_kinds.get(args.kind).entry_options},
            options=sub_mod.JobOptions(env, args.pip, args.image, args.submission_id, args.entrypoint_num_cpus,
                                       args.entrypoint_num_gpus),
        )
    except (ConfigError, OverrideError, sub_mod.SubmitError) as err:
        return _fail(f"{err}\nnothing was submitted")
    for note in result.warnings:
        print(f"dasp: warning: {note}", file=sys.stderr)
    print(f"entrypoint: {result.entrypoint}", file=sys.stderr)
    print(result.job_id)
    sys.stdout.flush()
    if not args.follow:
        return 0
    return _follow(sub_mod.client(args.address), result.job_id)


def _follow(job_client, job_id: str) -> int:
    try:
        status = sub_mod.follow(job_client, job_id)
    except KeyboardInterrupt:
        print(f"\nstopped following; the job goes on (dasp jobs stop {job_id} ends it)",
              file=sys.stderr)
        return 130
    info = job_client.get_job_info(job_id)
    msg = f": {info.message}" if info.message else ""
    print(f"job {job_id} {status}{msg}", file=sys.stderr)
    return _exit_code(status)


def _client(args):
    return sub_mod.client(args.address)


def run_list(args) -> int:
    try:
        jobs = _client(args).list_jobs()
    except sub_mod.SubmitError as err:
        return _fail(str(err))
    jobs = sorted(jobs, key=lambda j: j.start_time or 0)
    print(f"{'JOB ID':<40} {'STATUS':<10} {'KIND':<8} ENTRYPOINT")
    for job in jobs:
        kind = (job.metadata or {}).get("dasp_kind", "-")
        print(f"{job.submission_id or job.job_id or '-':<40} {sub_mod.status_name(job.status):<10} "
              f"{kind:<8} {job.entrypoint}")
    return 0


def run_status(args) -> int:
    try:
        info = _client(args).get_job_info(args.job_id)
    except sub_mod.SubmitError as err:
        return _fail(str(err))
    except RuntimeError as err:
        return _fail(str(err), 1)
    status = sub_mod.status_name(info.status)
    print(status)
    if info.message:
        print(info.message, file=sys.stderr)
    return 0


def run_logs(args) -> int:
    try:
        job_client = _client(args)
        if args.follow:
            return _follow(job_client, args.job_id)
        sys.stdout.write(job_client.get_job_logs(args.job_id))
    except sub_mod.SubmitError as err:
        return _fail(str(err))
    except RuntimeError as err:
        return _fail(str(err), 1)
    return 0


def run_stop(args) -> int:
    try:
        job_client = _client(args)
        stopped = job_client.stop_job(args.job_id)
    except sub_mod.SubmitError as err:
        return _fail(str(err))
    except RuntimeError as err:
        return _fail(str(err), 1)
    if not stopped:
        status = sub_mod.status_name(job_client.get_job_status(args.job_id))
        print(f"job {args.job_id} was not running ({status})", file=sys.stderr)
        print(status)
        return 0
    if args.no_wait:
        print("STOPPING")
        return 0
    status = sub_mod.wait_for_status(job_client, args.job_id, sub_mod.TERMINAL_STATUSES,
                                     timeout_s=120)
    print(status)
    return 0 if status in sub_mod.TERMINAL_STATUSES else 1
