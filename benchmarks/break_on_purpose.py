"""Break each guarded behaviour in a scratch checkout, run the fault test that guards it, and
restore it: every test must fail on its bug (issue 26). Run from a scratch worktree, never the
working tree:

    git worktree add ../scratch HEAD && cd ../scratch
    ../main/.venv/bin/python benchmarks/break_on_purpose.py > broken.log
"""
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path.cwd()
CASES = [
    ("killed worker resumes from its checkpoint", "pipeline/train/driver.py",
     "    state, restored = ckpt_io.load_latest(session.checkpoints())\n",
     "    state, restored = None, None  # BROKEN: every restart from step 0\n",
     "tests/pipeline/test_train.py::test_killed_worker_restarts_from_checkpoint_in_the_same_run"),
    ("training goes on through an MLflow outage", "pipeline/tracking/runs.py",
     "                self.outage = True\n                return False\n",
     "                raise  # BROKEN: an outage ends the run\n",
     "tests/pipeline/test_tracking.py::test_training_goes_on_through_an_mlflow_outage"),
    ("killed Ray Data teacher rewrites only the missing shards", "pipeline/teacher/job.py",
     '    """The ShardInfo of a complete output shard made from the same teacher and source, else None."""\n',
     '    """The ShardInfo of a complete output shard made from the same teacher and source, else None."""\n    return None  # BROKEN: a rerun rewrites every shard\n',
     "tests/pipeline/test_teacher.py::test_killed_teacher_job_rerun_writes_only_the_missing_shards[ray]"),
    ("a missing bucket fails before any work", "pipeline/storage.py",
     '    probe = join(url, f".dasp-write-probe-{uuid.uuid4().hex[:12]}")\n',
     '    return  # BROKEN: no write probe\n    probe = join(url, f".dasp-write-probe-{uuid.uuid4().hex[:12]}")\n',
     "tests/pipeline/test_destinations.py::test_missing_bucket_fails_before_any_work"),
]
env = dict(os.environ, PYTHONPATH=str(ROOT), PATH=f"{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}")
for what, rel, old, new, test in CASES:
    f = ROOT / rel
    src = f.read_text()
    assert src.count(old) == 1, (rel, old)
    f.write_text(src.replace(old, new))
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", test],
                       cwd=ROOT, env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    f.write_text(src)
    fail_lines = [line for line in p.stdout.splitlines() if line.startswith(("E ", "FAILED", "ERROR"))][:6]
    print(f"## {what}\nbroken: {rel}: {new.strip()}\ntest: {test}\nexit {p.returncode} in {time.time()-t0:.0f} s; "
          f"{p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ''}", flush=True)
    print("\n".join(fail_lines) + "\n", flush=True)
