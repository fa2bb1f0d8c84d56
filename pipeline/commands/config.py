"""`dasp config`: the config tree of every job kind.

    dasp config defaults KIND           # every key, its default and its description, as YAML
    dasp config check KIND FILE [key=value ...]   # validate a config file the way the job will
"""

from __future__ import annotations


def register(sub) -> None:
    from pipeline.cluster.kinds import KINDS

    p = sub.add_parser("config", help="Print a job kind's commented default config, or check a config file.")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    csub = p.add_subparsers(dest="config_command", metavar="CONFIG_COMMAND")
    d = csub.add_parser("defaults", help="Every key of a kind's config with its default and description (YAML).")
    d.add_argument("kind", choices=list(KINDS), help="the job kind")
    d.set_defaults(func=run_defaults)
    c = csub.add_parser("check", help="Validate a config file (and overrides) with the kind's model.")
    c.add_argument("kind", choices=list(KINDS), help="the job kind")
    c.add_argument("file", help="the YAML config file")
    c.add_argument("overrides", nargs="*", metavar="key=value", help="overrides, as the job takes them")
    c.set_defaults(func=run_check)


def run_defaults(args) -> int:
    from pipeline.cluster.kinds import get
    from pipeline.config import commented_defaults

    kind = get(args.kind)
    print(f"# dasp config defaults {kind.name}: {kind.summary}")
    print(commented_defaults(kind.model()))
    return 0


def run_check(args) -> int:
    from pipeline.cluster.kinds import get

    get(args.kind).load(args.file, args.overrides)  # a ConfigError is printed by cli.main, exit 2
    print(f"{args.file}: a valid {args.kind} config")
    return 0
