"""A trial's own folders: a killed trial's staging folder (its seeds' checkpoints) is removed by
the next trial, and a restored trial checkpoint is read whole, from a copy."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import JobConfig
from pipeline.tune.seeds import (
    STAGING_PREFIX,
    TRIAL_FILE,
    SeedGroup,
    remove_orphaned_staging,
    restored_copy,
    seed_folder,
)


def test_only_the_folders_of_dead_processes_go(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    gone = tmp_path / f"{STAGING_PREFIX}{dead.stdout.strip()}-abc"
    live = tmp_path / f"{STAGING_PREFIX}{os.getpid()}-def"
    other = tmp_path / f"{STAGING_PREFIX}old-style"  # no pid in the name: left alone
    for folder in (gone, live, other):
        (folder / "seed0").mkdir(parents=True)
        (folder / "seed0" / "checkpoint.pt").write_bytes(b"x")
    assert remove_orphaned_staging(str(tmp_path)) == [str(gone)]
    assert not gone.exists() and live.exists() and other.exists()


def _trial_checkpoint(folder, seeds):
    for seed in seeds:
        (folder / seed_folder(seed)).mkdir(parents=True)
        (folder / seed_folder(seed) / "checkpoint.pt").write_bytes(f"seed {seed}".encode())
    (folder / TRIAL_FILE).write_text('{"trial_id": "a", "config": {}, "step": 100}')
    return folder


def test_a_restored_trial_checkpoint_is_read_from_a_copy_that_outlives_its_source(tmp_path):
    """Under PBT, Ray may prune the cloned member's folder while this trial's seeds still read
    it, one turn after another: the seeds read a private copy (2026-12-25: one seed of an
    exploited trial resumed at step 100, the other found its folder gone)."""
    import ray.tune

    source = _trial_checkpoint(tmp_path / "checkpoint_000000", [0, 1])
    with restored_copy(ray.tune.Checkpoint.from_directory(str(source))) as restored:
        assert os.path.basename(restored).startswith(STAGING_PREFIX) and restored != str(source)
        shutil.rmtree(source)  # Ray's bookkeeping deletes the member's checkpoint
        assert (Path(restored) / "seed1" / "checkpoint.pt").read_bytes() == b"seed 1"
        assert (Path(restored) / TRIAL_FILE).exists()
    assert not Path(restored).exists()  # the copy goes with the trial
    with restored_copy(None) as nothing:
        assert nothing is None


def test_a_trial_checkpoint_lacking_a_seed_is_refused_not_half_restored(tmp_path):
    """Every seed resumes from the trial checkpoint, or the trial fails naming what is missing:
    a seed that silently started from step 0 beside the others failed later, far from the cause."""
    partial = _trial_checkpoint(tmp_path / "partial", [0])
    jobs = [JobConfig(seed=0), JobConfig(seed=1)]
    with pytest.raises(RuntimeError, match=r"trial checkpoint .*partial lacks seed1"):
        SeedGroup(jobs, None, str(partial))
    whole = _trial_checkpoint(tmp_path / "whole", [0, 1])
    group = SeedGroup(jobs, None, str(whole))
    assert group.restored_folder(1) == str(whole / "seed1")
