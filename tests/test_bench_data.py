"""The helpers behind bench_data's store-off-core pair: another process's CPU time is read
from /proc, and pinning moves every thread of this process, then restores the mask."""

import importlib.util
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from benchmarks import common

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_data", ROOT / "benchmarks" / "bench_data.py")
bench_data = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench_data)


# Each child reports its own CPU time, then blocks on stdin while the parent reads /proc: CPU
# seconds, not wall-clock ones, so a loaded machine changes nothing.
CHILD = """
import sys, time
while time.process_time() < {burn}:
    pass
print(time.process_time(), flush=True)
sys.stdin.read()
"""


def test_process_cpu_reads_what_the_child_itself_counts():
    children = {burn: subprocess.Popen([sys.executable, "-c", CHILD.format(burn=burn)], stdin=subprocess.PIPE,
                                       stdout=subprocess.PIPE, text=True) for burn in (0.0, 0.8)}
    try:
        reported = {burn: float(child.stdout.readline()) for burn, child in children.items()}
        read = {burn: common.process_cpu_s(child.pid) for burn, child in children.items()}
    finally:
        for child in children.values():
            child.communicate("")
    assert reported[0.8] >= 0.8
    for burn in children:  # /proc counts in clock ticks (10 ms)
        assert abs(read[burn] - reported[burn]) < 0.05, (burn, read, reported)
    assert read[0.8] - read[0.0] > 0.5, read


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs to pin to one of them")
def test_pinning_moves_every_thread_and_restores_the_mask():
    started, stop = threading.Event(), threading.Event()
    thread = threading.Thread(target=lambda: (started.set(), stop.wait()))
    thread.start()  # a thread that exists before the pinning, as the s3fs loop thread does
    started.wait()
    first = min(os.sched_getaffinity(0))
    before = bench_data.pin_this_process({first})
    try:
        assert os.sched_getaffinity(thread.native_id) == {first}
        assert os.sched_getaffinity(0) == {first}
    finally:
        bench_data.pin_this_process(before)
        stop.set()
        thread.join()
    assert os.sched_getaffinity(0) == before and len(before) >= 2
