"""The `dasp` command-line program. Each command group lives in a module of its own,
which adds its subparsers through ``register(subparsers)``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Modules that add subcommands; each defines register(subparsers).
COMMAND_MODULES = [
    "pipeline.commands.info",
    "pipeline.commands.data",
    "pipeline.commands.train",
    "pipeline.commands.teacher",
    "pipeline.commands.quickstart",
    "pipeline.commands.tune",
    "pipeline.commands.predict",
    "pipeline.commands.submit",
    "pipeline.commands.study",
    "pipeline.commands.config",
]


class Parser(argparse.ArgumentParser):
    """Every parser and subparser of `dasp`: an option is taken only as spelled (``--stag`` is
    an error, not ``--stage``), and a bad command line exits 2 with argparse's one line."""

    def __init__(self, *args, **kwargs):
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from dasp import __version__

    parser = Parser(prog="dasp", description="DASP nighttime self-supervised depth: data, training, search.")
    parser.add_argument("--version", action="version", version=f"dasp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from pipeline.cluster.runtime import quiet_libraries

    quiet_libraries()  # before any command module imports MLflow
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from dasp.torch_file import CheckpointError
    from pipeline.config import ConfigError
    from pipeline.overrides import OverrideError
    from pipeline.shards.manifest import ManifestNotFound
    from pipeline.storage import DestinationError
    from pipeline.tracking.errors import TrackingError

    try:
        result = args.func(args)
    except ManifestNotFound as err:  # the commonest first mistake: training before there is data
        return _error(args.command, f"{err} (make one with `dasp data synth --out DIR`, or run `make demo` "
                                    "first for demo_runs/data)")
    except (ConfigError, CheckpointError, DestinationError, TrackingError, OverrideError) as err:
        return _error(args.command, str(err))  # bad input: one line naming it
    except BrokenPipeError:  # `dasp ... | head`: the reader is gone; stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's flush at exit would raise again
        return 0
    return int(result or 0)


def _error(command: str, message: str) -> int:
    print(f"dasp {command}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
