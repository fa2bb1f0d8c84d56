"""`dasp quickstart`: the whole chain on the embedded synthetic default."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("quickstart", help="Data, teacher, priors, DASP, baseline and evaluation, locally.")
    p.add_argument("--tiny", action="store_true", help="The same chain at toy sizes (a few minutes, mostly Ray start-up).")
    p.add_argument("--fresh", action="store_true", help="Delete the root folder first; reuse nothing.")
    p.add_argument("--config", help="YAML of QuickstartConfig keys.")
    p.add_argument("overrides", nargs="*", help="key=value, e.g. root=/tmp/demo seed=1 job.train.max_steps=300")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.quickstart.config import load_quickstart_config
    from pipeline.quickstart.run import run_quickstart

    cfg = load_quickstart_config(args.config, args.overrides, tiny=args.tiny)
    run_quickstart(cfg, fresh=args.fresh)
    return 0
