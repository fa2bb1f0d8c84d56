"""The helpers behind bench_data's store-off-core pair: another process's CPU time is read
from /proc, and pinning moves every thread of this process, then restores the mask."""

import importlib.util
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from benchmarks import common

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_data", ROOT / "benchmarks" / "bench_data.py")
bench_data = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench_data)


def test_process_cpu_counts_a_busy_child_and_not_an_idle_one():
    busy = subprocess.Popen([sys.executable, "-c", "import time\nt=time.time()\nwhile time.time()-t<1.5: pass"])
    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(1.5)"])
    try:
        time.sleep(1.2)
        busy_s, idle_s = common.process_cpu_s(busy.pid), common.process_cpu_s(idle.pid)
    finally:
        busy.wait()
        idle.wait()
    assert busy_s > 0.5 and idle_s < 0.3, (busy_s, idle_s)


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
