"""The README's commands are the CLI's: every `dasp ...` line in its shell blocks parses with
`dasp`'s own parser, every config file it names exists, and every `make` target is in the
Makefile. (Running them is the demo's and the other tests' job; this catches a renamed flag.)"""

from __future__ import annotations

import itertools
import re
import shlex
from pathlib import Path

import pytest

from pipeline.cli import build_parser
from tests.conftest import REPO_ROOT

README = Path(REPO_ROOT) / "README.md"


def _shell_lines(text: str) -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    lines = [line.strip() for block in blocks for line in block.splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def _variants(line: str) -> list[list[str]]:
    """The argv lists one README line stands for: `[a b]` is optional (both forms), and a word
    `x|y|z` (outside quotes) is one of its alternatives."""
    line = re.split(r" [>|] ", line)[0]  # a redirection or a pipe ends the command
    words = shlex.split(line, comments=True)
    optional = [w for w in re.findall(r"\[([^\]]*)\]", line.split(" #")[0]) if "=" in w or w.startswith("-")]
    stripped = shlex.split(re.sub(r"\[[^\]]*\]", "", line), comments=True)
    forms = [words, stripped] if optional else [words]
    out = []
    for form in forms:
        form = [w.strip("[]") for w in form]
        choices = [w.split("|") if "|" in w and "=" not in w and "/" not in w else [w] for w in form]
        out += [list(c) for c in itertools.product(*choices)]
    return out


def _commands(prefix: str) -> list[list[str]]:
    lines = [line for line in _shell_lines(README.read_text()) if line.startswith(prefix + " ")]
    return [argv for line in lines for argv in _variants(line)]


def test_the_readme_shows_its_commands():
    assert len(_commands("dasp")) >= 30 and {"make demo", "make test"} <= {
        " ".join(argv[:2]) for argv in _commands("make")}


@pytest.mark.parametrize("argv", _commands("dasp"), ids=lambda argv: " ".join(argv[1:4]))
def test_each_dasp_command_in_the_readme_parses(argv, capsys):
    try:
        args = build_parser().parse_args(argv[1:])
    except SystemExit as stop:
        pytest.fail(f"`{shlex.join(argv)}` does not parse: {capsys.readouterr().err.strip()} (exit {stop.code})")
    assert getattr(args, "func", None), f"`{shlex.join(argv)}` names no command"
    config = getattr(args, "config", None)
    if config and not str(config).startswith(("s3://", "my_")):
        assert (Path(REPO_ROOT) / config).is_file(), f"`{shlex.join(argv)}`: no {config} in the repository"


def test_each_make_target_in_the_readme_is_in_the_makefile():
    targets = set(re.findall(r"^([\w-]+):", (Path(REPO_ROOT) / "Makefile").read_text(), flags=re.M))
    for argv in _commands("make"):
        assert argv[1] in targets, f"`{shlex.join(argv)}`: no target {argv[1]} in the Makefile"
