"""pipeline.train.runner.LocalSession: where an in-process run keeps its checkpoints (no Ray)."""

from __future__ import annotations

import pytest

from pipeline.train.runner import LocalSession


def _report(session: LocalSession, tmp_path, step: int, checkpoint: bool = True) -> None:
    folder = tmp_path / f"made-{step}"
    folder.mkdir()
    (folder / "checkpoint.pt").write_text(f"step {step}")
    session.report({"step": step}, str(folder) if checkpoint else None)


def test_checkpoints_are_kept_newest_first_and_pruned(tmp_path):
    run = tmp_path / "run"
    session = LocalSession(str(run), keep=2)
    assert session.latest_checkpoint() is None
    for step in (1, 2, 3):
        _report(session, tmp_path, step)
    _report(session, tmp_path, 4, checkpoint=False)  # metrics only: no folder
    assert session.last_metrics == {"step": 4}
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint_000001", "checkpoint_000002"]
    assert [open(f"{c}/checkpoint.pt").read() for c in session.checkpoints()] == ["step 3", "step 2"]
    assert session.latest_checkpoint() == str(run / "checkpoint_000002")


def test_a_restarted_session_numbers_on_and_drops_a_half_copied_folder(tmp_path):
    run = tmp_path / "run"
    first = LocalSession(str(run), keep=3)
    _report(first, tmp_path, 1)
    (run / "checkpoint_000001.partial").mkdir()  # a copy that a crash cut short
    again = LocalSession(str(run), keep=3)
    assert not (run / "checkpoint_000001.partial").exists()
    assert list(again.checkpoints()) == [str(run / "checkpoint_000000")]
    _report(again, tmp_path, 2)
    assert again.latest_checkpoint() == str(run / "checkpoint_000001")


def test_in_process_runs_need_a_local_folder():
    with pytest.raises(ValueError, match="local storage_path"):
        LocalSession("s3://bucket/runs/x")
