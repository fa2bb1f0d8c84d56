"""benchmarks/suite_cpu.py: a child's CPU seconds land under its kind of process, and the
machine's busy time covers them (CPU seconds, not wall ones: a loaded machine changes nothing)."""

import sys

from benchmarks import suite_cpu

# Burns 1.5 s of its own CPU time, then exits.
BURN = "import time\nwhile time.process_time() < 1.5:\n    pass\n"


def test_a_child_s_cpu_is_counted_under_its_kind(tmp_path, monkeypatch):
    monkeypatch.setattr(suite_cpu.common, "RESULTS", tmp_path)
    result = suite_cpu.main(["--name", "tiny", "--interval", "0.1", "--", sys.executable, "-c", BURN])
    assert result["returncode"] == 0 and (tmp_path / "tiny.json").exists()
    assert result["cpu_s_per_kind"]["other Python"] >= 1.3  # the child, seen to its end (and the rest)
    # Nothing counted twice: the processes' CPU is within the machine's busy time.
    assert 1.3 <= sum(result["cpu_s_per_kind"].values()) <= 1.1 * result["busy_core_s"] + 1.0  # tick rounding


def test_kinds_follow_the_latest_command_line():
    assert suite_cpu.kind_of("ray::RayTrainWorker.train_fn") == "Ray Train worker"
    assert suite_cpu.kind_of("/x/python -m moto.server -p 1") == "moto"
    assert suite_cpu.kind_of("python -u -c import sys;exec(eval(sys.stdin.readline()))") == "pytest-xdist worker"
    assert suite_cpu.kind_of("") == "kernel thread"
