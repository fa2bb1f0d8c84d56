"""`dasp study --config benchmarks/studies/X.yaml [--rerun] [--rows A,B | --report-only | --prepare-only] [key=value ...]`:
the quality study (rows x seeds of training + evaluation, then Tables I-III, the validation
curve and the picture grid). See pipeline/study/run.py."""

from __future__ import annotations


def _row_names(text: str) -> list[str]:
    """``--rows A,B``: the row names; none at all would train every row, so it is refused."""
    import argparse

    names = [name for name in text.split(",") if name]
    if not names:
        raise argparse.ArgumentTypeError(f"names no row: {text!r} (e.g. --rows p3_stlm_only,p4_aslm_only)")
    return names


def register(sub) -> None:
    p = sub.add_parser("study", help="Quality study: rows x seeds, then the paper's Tables I-III, curve, grid.")
    p.add_argument("--config", required=True, help="Study YAML (benchmarks/studies/*.yaml).")
    p.add_argument("--rerun", action="store_true", help="Redo every row x seed, even finished ones.")
    only = p.add_mutually_exclusive_group()
    only.add_argument("--report-only", action="store_true", help="Only rebuild tables, plot and grid.")
    only.add_argument("--prepare-only", action="store_true",
                   help="Only make (or check) the data, the day teacher and its priors, then stop: what a search "
                        "on the study's data reads (jobs/configs/tune.yaml's job.data.*).")
    only.add_argument("--rows", type=_row_names, metavar="ROW[,ROW]",  # with --report-only it would train nothing
                      help="Train only these rows now (every seed of each); the report still reads every finished row.")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="StudyConfig overrides, e.g. base_overrides.train.max_steps=50 seeds=[0].")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.study.config import load_study_config
    from pipeline.study.run import run_study

    cfg, config_dir = load_study_config(args.config, args.overrides)  # a ConfigError: cli.main, exit 2
    if args.prepare_only:
        from pathlib import Path

        from pipeline.study.config import Study
        from pipeline.study.run import prepare

        study = Study(cfg, config_dir)
        prepare(study)
        priors = f", priors {study.prior_url}" if Path(study.prior_url, "manifest.json").exists() else ""
        print(f"[study] prepared: windows {study.windows_url}, teacher {study.teacher_ckpt}{priors}")
        return 0
    run_study(cfg, config_dir, rerun=args.rerun, report_only=args.report_only, only_rows=args.rows)
    return 0
