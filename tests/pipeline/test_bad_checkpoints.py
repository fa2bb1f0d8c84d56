"""Bad checkpoints, tried as a user would: every command that takes one says in one line
which file is wrong and what was expected, with exit status 2 (no torch.load traceback)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from pipeline.cli import main


def _cases(tmp_path: Path, good: str) -> dict[str, tuple[str, str]]:
    """name -> (checkpoint argument, a regular expression the error must match)."""
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.pt"
    data = Path(good).read_bytes()
    truncated.write_bytes(data[: len(data) // 3])
    text = tmp_path / "notes.pt"
    text.write_text("these are my notes, not a checkpoint\n")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    md2 = tmp_path / "md2"
    md2.mkdir()
    (md2 / "encoder.pth").write_bytes(b"\x80\x02garbage")
    (md2 / "depth.pth").write_bytes(b"")
    return {
        "empty": (str(empty), re.escape(f"{empty}: the file is empty (expected a dasp-checkpoint-v1 file")),
        "truncated": (str(truncated), re.escape(f"{truncated}: truncated or not a torch checkpoint")),
        "text": (str(text), re.escape(f"{text}: truncated or not a torch checkpoint")),
        "other kind": (str(other), re.escape(f"{other} is not a dasp-checkpoint-v1 checkpoint (format: None)")),
        "missing": (str(tmp_path / "nope.pt"), re.escape(f"{tmp_path / 'nope.pt'}: no such file")),
        "monodepth2 folder": (str(md2), re.escape(f"{md2 / 'encoder.pth'}: truncated or not a torch checkpoint ")),
        "empty folder": (str(tmp_path), re.escape(str(tmp_path)) + r"'? has (no|neither checkpoint.pt nor) .*encoder.pth"),
        "unknown model": ("models:/no-such-model/1", re.escape("models:/no-such-model/1: cannot resolve the registered model")),
    }


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    # Only MLflow's own INFO lines (creating a fresh store) may come before the error.
    assert all(" INFO mlflow" in line for line in lines[:-1]) and "Traceback" not in lines[-1], lines
    return lines[-1]


def test_eval_names_the_bad_checkpoint(tmp_path, random_teacher, mlflow_store, capsys):
    for name, (checkpoint, expected) in _cases(tmp_path, random_teacher).items():
        err = _one_line_error(capsys, ["eval", "--checkpoint", checkpoint, "--data", str(tmp_path / "data"),
                                       "--no-mlflow", f"tracking.tracking_uri={mlflow_store}"])
        assert err.startswith("dasp eval: error: ") and re.search(expected, err), (name, err)


def test_teacher_names_the_bad_checkpoint_before_any_work(tmp_path, random_teacher, mlflow_store, capsys):
    out = tmp_path / "priors"
    for name, (checkpoint, expected) in _cases(tmp_path, random_teacher).items():
        err = _one_line_error(capsys, ["teacher", "--checkpoint", checkpoint, "--windows", str(tmp_path / "w"),
                                       "--out", str(out), f"tracking.tracking_uri={mlflow_store}"])
        assert err.startswith("dasp teacher: error: ") and re.search(expected, err), (name, err)
    assert not out.exists()


def test_exit_status_of_the_installed_command(tmp_path):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "eval", "--checkpoint", str(empty),
                           "--data", str(tmp_path), "--no-mlflow"], capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == (f"dasp eval: error: {empty}: the file is empty "
                                   "(expected a dasp-checkpoint-v1 file written by dasp train)")


@pytest.mark.parametrize("bad", [b"", b"PK\x03\x04 cut"])
def test_imagenet_file_errors_name_the_setting(tmp_path, bad):
    from dasp.nets.encoder import load_imagenet_state
    from dasp.torch_file import CheckpointError

    path = tmp_path / "resnet18.pth"
    path.write_bytes(bad)
    with pytest.raises(CheckpointError, match=rf"{path}: .*method.model.imagenet_weights"):
        load_imagenet_state(str(path), 18)
