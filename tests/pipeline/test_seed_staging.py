"""A killed trial's staging folder (its seeds' checkpoints) is removed by the next trial."""

import os
import subprocess
import sys

from pipeline.tune.seeds import STAGING_PREFIX, remove_orphaned_staging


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
