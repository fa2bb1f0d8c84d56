"""The shared MLflow server under the load of a search; writes benchmarks/results/bench_mlflow.json.

N concurrent writer processes (tests/fixtures/mlflow_writer.py: the project's own
``tracking.run`` / ``RunLogger`` path) each log STEPS steps of 2 metrics, flushed every 20
steps as the trainer flushes at checkpoints, and 2 artifacts of ARTIFACT_KIB KiB. Side by side
in one run, on loopback, with the same number of server workers:

- ``postgres``: infra/mlflow's entrypoint (basic auth, PostgreSQL 15, artifacts proxied to
  moto S3), as tests/fixtures/mlflow_auth.py starts it;
- ``sqlite``: a plain ``mlflow server`` over sqlite, artifacts proxied to a local folder.

Per backend, the median over rounds of: metric points per second (all points over the slowest
writer's logging time), artifact MiB/s (all bytes over the slowest writer's artifact time), the
round's wall time, and whether every point arrived exactly once with no run left RUNNING.

Usage: .venv/bin/python benchmarks/bench_mlflow.py [--writers 8] [--steps 200] [--artifact-kib 256] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.common import median, write  # noqa: E402


def run_round(uri: str, env: dict, experiment: str, writers: int, steps: int, kib: int) -> dict:
    import mlflow

    from tests.fixtures.mlflow_writer import METRICS

    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "tests.fixtures.mlflow_writer", uri, experiment, f"w{i}",
                               str(steps), str(kib)], env=env, cwd=str(REPO), stdout=subprocess.PIPE, text=True)
             for i in range(writers)]
    results = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    wall = time.perf_counter() - t0
    client = mlflow.MlflowClient(uri)
    complete = all(p.returncode == 0 for p in procs)
    for r in results:
        run = client.get_run(r["run_id"])
        complete &= run.info.status == "FINISHED"
        for key in METRICS:
            complete &= sorted(m.step for m in client.get_metric_history(r["run_id"], key)) == list(range(1, steps + 1))
    points = sum(r["points"] for r in results)
    mib = sum(r["artifact_bytes"] for r in results) / 2**20
    return {"points_per_s": points / max(r["metrics_s"] for r in results),
            "artifact_mib_per_s": mib / max(r["artifacts_s"] for r in results),
            "wall_s": wall, "points": points, "artifact_mib": mib, "complete": bool(complete)}


def summarise(rounds: list[dict]) -> dict:
    return {"points_per_s": median(r["points_per_s"] for r in rounds),
            "artifact_mib_per_s": median(r["artifact_mib_per_s"] for r in rounds),
            "wall_s": median(r["wall_s"] for r in rounds),
            "every_point_once": all(r["complete"] for r in rounds), "rounds": rounds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--writers", type=int, default=8)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--artifact-kib", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--server-workers", type=int, default=2)
    args = parser.parse_args()

    from tests.fixtures.mlflow_auth import start_auth_server, stop_auth_server
    from tests.fixtures.s3 import MOTO_CREDENTIALS, start_moto_server, stop_moto_server
    from tests.fixtures.services import start_mlflow_server, stop_mlflow_server

    root = Path(tempfile.mkdtemp(prefix="bench-mlflow-"))
    s3 = start_moto_server()
    os.environ.update(MOTO_CREDENTIALS, AWS_ENDPOINT_URL=s3.endpoint_url)
    backends: dict = {}
    try:
        auth = start_auth_server(s3, root / "postgres", workers=args.server_workers)
        try:
            auth.create_user("bench", "bench-password-1234")
            env = {k: v for k, v in os.environ.items() if not k.startswith(("AWS_", "MLFLOW_TRACKING_"))}
            env.update(MLFLOW_TRACKING_USERNAME="bench", MLFLOW_TRACKING_PASSWORD="bench-password-1234")
            exp_id = auth.experiment_id("bench")
            auth.grant("bench", exp_id, "EDIT")
            os.environ.update(auth.admin_env())  # this process reads the runs back as the admin
            backends["postgres"] = summarise([run_round(auth.url, env, "bench", args.writers, args.steps,
                                                        args.artifact_kib) for _ in range(args.rounds)])
            for k in auth.admin_env():
                os.environ.pop(k)
        finally:
            stop_auth_server(auth)
        (root / "sqlite").mkdir()
        url, proc = start_mlflow_server(root / "sqlite", workers=args.server_workers)
        try:
            env = {k: v for k, v in os.environ.items() if not k.startswith(("AWS_", "MLFLOW_TRACKING_"))}
            backends["sqlite"] = summarise([run_round(url, env, "bench", args.writers, args.steps, args.artifact_kib)
                                            for _ in range(args.rounds)])
        finally:
            stop_mlflow_server(proc)
    finally:
        stop_moto_server(s3)
    for name, b in backends.items():
        print(f"{name:9s} {b['points_per_s']:8.0f} points/s  {b['artifact_mib_per_s']:6.1f} MiB/s  "
              f"round {b['wall_s']:5.1f} s  every point once: {b['every_point_once']}")
    write("bench_mlflow", {"config": vars(args), "backends": backends,
                           "ratio_postgres_to_sqlite": {
                               k: backends["postgres"][k] / backends["sqlite"][k]
                               for k in ("points_per_s", "artifact_mib_per_s")}})


if __name__ == "__main__":
    main()
