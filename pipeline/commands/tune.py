"""`dasp tune`: hyperparameter search over distributed trainings (pipeline/tune/)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("tune", help="Search λ weights and the lr schedule with Ray Tune (ASHA + Optuna, or PBT), "
                                     "each config judged on seeds_per_trial seeds.")
    p.add_argument("--config", help="Search YAML (jobs/configs/tune.yaml); defaults apply without one.")
    p.add_argument("--resume", action="store_true",
                   help="Continue an interrupted search of the same name (Tuner.restore); finished trials are kept.")
    p.add_argument("--report-only", action="store_true",
                   help="Write the report (report.md, trials.json, figures, best.yaml) of the search as its "
                        "folder holds it now, e.g. while it runs or after a kill; trains nothing.")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray).")
    p.add_argument("overrides", nargs="*",
                   help="key=value overrides of the search, e.g. num_samples=8 job.train.max_steps=40")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.tune.config import load_tune_config
    from pipeline.tune.search import run_tune

    cfg = load_tune_config(args.config, args.overrides)
    outcome = run_tune(cfg, resume=args.resume, ray_address=args.address, report_only=args.report_only)
    if outcome.best_yaml is None:
        return 1
    print(f"\nbest config: {outcome.best_yaml}\n  train it: dasp train --config {outcome.best_yaml}")
    if outcome.parent_run_id:
        from pipeline.tracking.runs import mlflow_ui_hint
        from pipeline.tune.config import base_job

        print(f"MLflow parent run {outcome.parent_run_id}: "
              f"{mlflow_ui_hint(base_job(cfg).resolved().tracking.tracking_uri)}")
    return 0
