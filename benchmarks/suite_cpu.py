"""Where a command's CPU goes: every process's CPU time, sampled from /proc, by kind of process.

Runs a command (by default the test suite as `make test` runs it) and, every ``--interval``
seconds, reads each process's user + system time from /proc. A process is counted under the
kind its latest command line names (a Ray worker renames itself ``ray::RayTrainWorker`` once it
is an actor). At the end it writes the machine's busy and idle core-seconds over the run and the
CPU seconds per kind to ``benchmarks/results/<name>.json``. A process that ends between two
samples loses at most one interval of its CPU time.

This is how the README's testing section found the suite's floor: 2169 core-seconds of work in
a 1288-s run on 2 cores (2026-12-22), 18 min even if perfectly packed.

Usage: .venv/bin/python benchmarks/suite_cpu.py [--name suite_cpu] [--interval 2] [-- COMMAND ...]
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import common  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")
DEFAULT_COMMAND = [sys.executable, "-m", "pytest", "-q", "-n", "2", "--dist", "loadgroup"]
# (fragment of the command line, kind): the first fragment found names the kind.
KINDS = (
    ("moto.server", "moto"), ("mlflow server", "mlflow server"), ("uvicorn", "mlflow server"),
    ("postgres", "postgres"), ("chromium", "chromium"),
    ("ray::RayTrainWorker", "Ray Train worker"), ("ray::MapWorker", "Ray Data worker"),
    ("ray::", "other Ray actor"), ("default_worker.py", "idle Ray worker"),
    ("raylet", "Ray system"), ("gcs_server", "Ray system"), ("dashboard", "Ray system"), ("ray/_private", "Ray system"),
    ("exec(eval(sys.stdin", "pytest-xdist worker"), ("pytest", "pytest"), ("pipeline.cli", "dasp CLI"),
    ("bin/dasp", "dasp CLI"), ("python", "other Python"),
)


def kind_of(cmdline: str) -> str:
    for fragment, kind in KINDS:
        if fragment in cmdline:
            return kind
    return "other" if cmdline else "kernel thread"


def processes() -> dict[tuple[int, str], tuple[str, float]]:
    """``(pid, start time) -> (kind, CPU seconds)`` of every process now."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError):  # ended meanwhile
            continue
        found[(int(entry), fields[19])] = (kind_of(cmdline), (int(fields[11]) + int(fields[12])) / TICKS)
    return found


def machine_seconds() -> tuple[float, float]:
    """(all, idle) core-seconds since boot, from /proc/stat."""
    values = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    return sum(values) / TICKS, (values[3] + values[4]) / TICKS


def measure(command: list[str], interval: float) -> dict:
    """Run ``command`` to its end; its exit code, wall time and the CPU per kind of process."""
    before = processes()
    total0, idle0 = machine_seconds()
    t0 = time.monotonic()
    seen: dict[tuple[int, str], tuple[str, float]] = {}
    proc = subprocess.Popen(command)
    while proc.poll() is None:
        seen.update(processes())
        time.sleep(interval)
    seen.update(processes())
    total1, idle1 = machine_seconds()
    per_kind: collections.Counter = collections.Counter()
    for key, (kind, cpu) in seen.items():
        per_kind[kind] += cpu - (before[key][1] if key in before else 0.0)
    return {"command": command, "returncode": proc.returncode, "wall_s": time.monotonic() - t0,
            "busy_core_s": (total1 - total0) - (idle1 - idle0), "idle_core_s": idle1 - idle0,
            "cpu_s_per_kind": {kind: round(cpu, 2) for kind, cpu in per_kind.most_common()}}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--name", default="suite_cpu", help="results/<name>.json")
    parser.add_argument("--interval", type=float, default=2.0, help="seconds between samples")
    parser.add_argument("command", nargs="*", help="the command to measure (after --); default: the test suite")
    args = parser.parse_args(argv)
    result = measure(args.command or DEFAULT_COMMAND, args.interval)
    print(f"[suite_cpu] {result['wall_s']:.0f} s wall, {result['busy_core_s']:.0f} core-s busy, "
          f"{result['idle_core_s']:.0f} idle; " + ", ".join(f"{k} {v:.0f} s" for k, v in result["cpu_s_per_kind"].items()
                                                           if v >= 1), flush=True)
    common.write(args.name, result)
    return result


if __name__ == "__main__":
    sys.exit(main()["returncode"])
