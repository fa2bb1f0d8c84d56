"""`dasp train` and `dasp eval`."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("train", help="Train a stage (day | dasp | night_baseline) on Ray Train.")
    p.add_argument("--config", help="Job YAML (jobs/configs/*.yaml); defaults apply without one.")
    p.add_argument("--stage", choices=["day", "dasp", "night_baseline"], help="Shortcut for stage=...")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray).")
    p.add_argument("overrides", nargs="*", help="key.sub=value overrides, e.g. method.optim.batch_size=4")
    p.set_defaults(func=run_train)

    e = sub.add_parser("eval", help="Evaluate a checkpoint on night test shards (7 metrics, 40/60 m).")
    e.add_argument("--checkpoint", required=True, help="checkpoint.pt, its folder, or a Monodepth2 folder.")
    e.add_argument("--data", required=True, help="Window dataset URL (local path or s3://).")
    e.add_argument("--split", default="test", help="Split to score (default: test).")
    e.add_argument("--domain", default="night", choices=["day", "night"],
                   help="Domain to score (default: night; day scores a teacher in its own domain).")
    e.add_argument("--config", help="Job YAML whose eval and tracking sections apply.")
    e.add_argument("--name", default=None, help="MLflow run name (default: eval-<checkpoint folder>).")
    e.add_argument("--no-mlflow", dest="mlflow", action="store_false", help="Print only.")
    e.add_argument("overrides", nargs="*", help="key.sub=value overrides of the job config.")
    e.set_defaults(func=run_eval)


def _load(args):
    from pipeline.config import load_job_config

    extra = {"stage": args.stage} if getattr(args, "stage", None) else None
    return load_job_config(args.config, args.overrides, extra=extra)


def run_train(args) -> int:
    from pipeline.train.driver import train

    job = _load(args)
    result = train(job, ray_address=args.address)
    print(f"final checkpoint: {result.checkpoint_path}")
    if result.run_id:
        from pipeline.tracking.runs import mlflow_ui_hint

        print(f"MLflow run {result.run_id}: {mlflow_ui_hint(job.resolved().tracking.tracking_uri)}")
    return 0


def run_eval(args) -> int:
    from pipeline.evaluate import evaluate_job

    job = _load(args)
    evaluate_job(job, args.checkpoint, args.data, args.split, name=args.name, log=args.mlflow,
                 domain=args.domain)
    return 0
