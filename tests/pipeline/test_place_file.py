"""storage.place_local_file: a checkpoint kept twice costs its bytes once, and a copy cut short
is never taken for the file."""

import os

import pytest

from pipeline import storage


def test_a_placed_file_is_a_hard_link_with_the_same_bytes(tmp_path):
    src, dst = tmp_path / "ray" / "checkpoint.pt", tmp_path / "demo" / "checkpoint.pt"
    src.parent.mkdir()
    dst.parent.mkdir()
    src.write_bytes(b"weights" * 1000)
    (tmp_path / "demo" / "checkpoint.pt.partial").write_bytes(b"cut short")  # an earlier attempt's
    storage.place_local_file(src, dst)
    assert dst.read_bytes() == src.read_bytes()
    assert os.stat(src).st_ino == os.stat(dst).st_ino  # one copy on disk
    assert not (tmp_path / "demo" / "checkpoint.pt.partial").exists()
    src.unlink()  # Ray rotating its checkpoints away leaves the placed file whole
    assert dst.read_bytes() == b"weights" * 1000


def test_across_filesystems_it_copies(tmp_path):
    shm = "/dev/shm"  # tmpfs: another filesystem than tmp_path's, where the link fails
    if not os.path.isdir(shm) or os.stat(shm).st_dev == os.stat(tmp_path).st_dev:
        pytest.skip("no second filesystem at /dev/shm here")
    src = tmp_path / "a.pt"
    src.write_bytes(b"x" * 10)
    dst = os.path.join(shm, f"dasp-place-{os.getpid()}.pt")
    try:
        storage.place_local_file(src, dst)
        assert open(dst, "rb").read() == b"x" * 10 and os.stat(dst).st_ino != os.stat(src).st_ino
    finally:
        os.remove(dst)
