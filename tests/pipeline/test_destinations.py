"""Destinations that refuse writes: a bucket that does not exist, a full filesystem. The
error comes before any work (or at the first write), names the location, and nothing
half-written is left looking complete."""

import re
import subprocess
import time
import uuid

import pytest

from pipeline.cli import main

pytestmark = pytest.mark.timeout(300)

TINY = ["height=64", "width=96", "num_train_day_sequences=1", "num_train_night_sequences=1",
        "num_val_sequences=1", "num_test_sequences=1", "frames_per_sequence=6", "num_workers=0"]


def _error_line(capsys) -> str:
    """The one error line (the progress bar redraws itself with carriage returns around it)."""
    err = capsys.readouterr().err
    errors = re.findall(r"dasp \w+: error: [^\r\n]*", err)
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


def test_missing_bucket_fails_before_any_work(s3_server, tiny_local_dataset, random_teacher, capsys):
    """`data synth`, `teacher` and `train` each exit 2 with one line naming the URL, before
    Ray or any net starts."""
    import ray

    ray_was_up = ray.is_initialized()  # a session fixture may have started one already
    url = f"s3://no-such-bucket-{uuid.uuid4().hex[:8]}/data"
    reason = "FileNotFoundError: The specified bucket does not exist"
    t0 = time.monotonic()
    assert main(["data", "synth", "--out", url, *TINY]) == 2
    assert _error_line(capsys) == f"dasp data: error: cannot write to {url}: {reason}"
    assert time.monotonic() - t0 < 30

    assert main(["teacher", "--windows", tiny_local_dataset, "--checkpoint", random_teacher,
                 "--out", f"{url}/priors", "tracking.enabled=false"]) == 2
    assert _error_line(capsys) == f"dasp teacher: error: cannot write to {url}/priors: {reason}"
    assert ray.is_initialized() == ray_was_up

    assert main(["train", f"data.windows_url={tiny_local_dataset}", "stage=night_baseline",
                 f"train.storage_path={url}/runs", "name=refused", "tracking.enabled=false"]) == 2
    assert _error_line(capsys) == f"dasp train: error: cannot write to {url}/runs/refused: {reason}"
    assert ray.is_initialized() == ray_was_up


@pytest.fixture
def full_filesystem(tmp_path):
    """A 256 KiB tmpfs: smaller than one shard of the tiny dataset (skipped where this
    process may not mount one)."""
    mount = tmp_path / "tiny-fs"
    mount.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here to fill ({proc.stderr.strip() or 'mount failed'})")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)


def test_full_filesystem_fails_at_the_first_write_and_leaves_nothing(full_filesystem, capsys):
    out = full_filesystem / "data"
    assert main(["data", "synth", "--out", str(out), *TINY]) == 2
    line = _error_line(capsys)
    assert line.startswith(f"dasp data: error: cannot write {out}/") and "No space left on device" in line
    assert sorted(p.name for p in out.iterdir()) == []  # no shard, no temporary file, no manifest
