"""A user's common mistakes: each is one line on stderr naming what is wrong, and exit 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pipeline.cli import main
from tests.conftest import REPO_ROOT

DEMO = f"{REPO_ROOT}/jobs/configs/demo.yaml"


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("argv, says", [
    (["train", "--config", DEMO, "--stage", "day", "data.windows_url=/nonexistent"],
     ["no manifest.json at /nonexistent", "dasp data synth --out", "make demo"]),
    (["train", "--config", DEMO, "method.loss"], ["'method.loss' is not key=value", "method.optim.lr_peak=1e-4"]),
    (["train", "--config", DEMO, "method.loss.lambda_phot=1"],
     ["method.loss.lambda_phot", "did you mean method.loss.lambda_photo?"]),
    (["train", "--config", DEMO, "method.optim.lr_peek=1", "train.max_steps=5"], ["did you mean method.optim.lr_peak?"]),
    (["train", "--config", DEMO, "--stag", "day"], ["unrecognized arguments: --stag", "dasp --help"]),
    (["data", "synth", "--out", "/tmp/never-written", "height=95"],
     ["height", "multiple of 32", "got 95", "try 96"]),
    (["tune", "--config", f"{REPO_ROOT}/jobs/configs/tune.yaml", "job.method.loss.use_geom=false",
      "space.method.loss.use_geom=null"], ["space.method.loss.lambda_geom does nothing: method.loss.use_geom is false"]),
])
def test_each_mistake_is_one_line_and_exit_2(argv, says, capsys):
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse's own refusals exit from inside parse_args
        code = stop.code
    assert code == 2
    line = _one_line(capsys)
    assert all(s in line for s in says), line


def test_a_closed_pipe_ends_quietly():
    proc = subprocess.run(f"{sys.executable} -m pipeline.cli config defaults train | head -1", shell=True,
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
                          executable="/bin/bash")
    assert proc.stdout.startswith("# dasp config defaults train") and proc.stderr == "", proc.stderr
    piped = subprocess.run(f"set -o pipefail; {sys.executable} -m pipeline.cli config defaults train | head -1",
                           shell=True, cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
                           executable="/bin/bash")
    assert piped.returncode == 0, piped.stderr
