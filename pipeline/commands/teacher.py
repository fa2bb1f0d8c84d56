"""`dasp teacher`: precompute the day teacher's prior depth sequences into shards."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("teacher", help="Run the frozen day teacher over day shards (Ray Data) into prior shards.")
    p.add_argument("--config", help="Teacher YAML (jobs/configs/teacher.yaml).")
    p.add_argument("--windows", dest="windows_url", help="Source window dataset URL.")
    p.add_argument("--checkpoint", help="Day-stage checkpoint or Monodepth2 folder.")
    p.add_argument("--out", dest="out_url", help="Prior dataset URL to write.")
    p.add_argument("--address", help="Ray cluster address (default: a local Ray).")
    p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. concurrency=4")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.teacher.config import load_teacher_config
    from pipeline.teacher.job import run_teacher

    extra = {k: getattr(args, k) for k in ("windows_url", "checkpoint", "out_url") if getattr(args, k)}
    cfg = load_teacher_config(args.config, args.overrides, extra=extra)
    run_teacher(cfg, ray_address=args.address)
    return 0
