"""`dasp study --config benchmarks/studies/X.yaml [--rerun] [--report-only] [key=value ...]`:
the quality study (rows x seeds of training + evaluation, then Tables I-III, the validation
curve and the picture grid). See pipeline/study.py."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("study", help="Quality study: rows x seeds, then the paper's Tables I-III, curve, grid.")
    from pipeline.study import add_arguments

    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.study import run_from_args

    return run_from_args(args)
