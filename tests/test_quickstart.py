"""`dasp quickstart --tiny` end to end in a temporary folder: data, teacher, priors, DASP on
2 Ray workers, the baseline, and the evaluation table; then a second run reuses everything."""

import json
import math
import os
import subprocess
import sys

import mlflow
import pytest
import torch

from tests.console import check_console


def test_the_demo_trains_both_students_and_the_priors_on_ray_and_tiny_only_dasp():
    from pipeline.quickstart.config import load_quickstart_config

    demo, tiny = load_quickstart_config(), load_quickstart_config(tiny=True)
    assert (demo.num_workers, demo.baseline_workers, demo.priors_executor) == (2, 2, "ray")  # same layout
    assert (tiny.num_workers, tiny.baseline_workers, tiny.teacher_workers, tiny.priors_executor) == (2, 0, 0, "local")
    override = load_quickstart_config(overrides=["baseline_workers=1", "priors_executor=local"])
    assert (override.baseline_workers, override.priors_executor) == (1, "local")
    with pytest.raises(ValueError, match="priors_executor"):
        load_quickstart_config(overrides=["priors_executor=dask"])


@pytest.mark.ray  # DASP on 2 Ray workers
@pytest.mark.timeout(900)
def test_quickstart_tiny_end_to_end(tmp_path):
    root = tmp_path / "qs"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AWS_", "MLFLOW_"))}
    # log_checkpoints=true: MLflow's copies are checked below (make demo leaves them out: its disk)
    cmd = [sys.executable, "-m", "pipeline.cli", "quickstart", "--tiny", f"root={root}", "log_checkpoints=true"]
    # bytes, decoded here: text=True's universal newlines would hide a progress bar's \r
    out = subprocess.run(cmd, capture_output=True, env=env, timeout=850, stdin=subprocess.DEVNULL)
    out.stdout, out.stderr = out.stdout.decode(), out.stderr.decode()
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    console = check_console(out.stdout + out.stderr)  # the console rule (tests/console.py)
    assert not console.problems(), console.problems()
    assert console.total >= 60  # the rule was applied to a whole run's output
    table = [line for line in out.stdout.splitlines() if line.startswith("| ") and " m |" in line]
    labels = {line.split("|")[1].strip() for line in table}
    assert labels == {"teacher (day test)", "teacher (night test)", "DASP", "night-only Monodepth2",
                      "DASP (final)", "night-only Monodepth2 (final)"}  # each evaluation's own table too
    results = json.loads((root / "quickstart_results.json").read_text())
    assert {row["domain"] for row in results["rows"].values()} == {"day", "night"}
    for row in results["rows"].values():
        for cap in ("40", "60"):
            assert all(math.isfinite(v) for v in row[cap].values())
            assert row[cap]["const_abs_rel"] > 0
        assert {"spread", "log_corr", "saturated"} <= set(row["health"])
    assert "mlflow ui --backend-store-uri" in out.stdout
    # Students are reported at their best checkpoint on validation; the final ones are scored too.
    assert results["reported_checkpoint"].startswith("best on validation")
    assert set(results["final_rows"]) == {"DASP", "night-only Monodepth2"}
    for name in ("dasp", "night-baseline"):
        best = torch.load(root / name / "best.pt", weights_only=True)
        final = torch.load(root / name / "checkpoint.pt", weights_only=True)
        assert best["step"] <= final["step"] and best["extra"]["best"] == final["extra"]["best"]
    assert not (root / "ray" / "teacher-day" / "best").exists()  # train.keep_best off: read at its final one
    assert (root / "ray" / "dasp" / "best" / "checkpoint.pt").is_file()
    assert "their final ones on the test split: DASP " in out.stdout
    startup = results["ray_startup_s"]  # DASP trains on 2 Ray workers: a start-up, shorter than the stage
    assert 0 < startup["dasp"] < results["timings_s"]["dasp"]
    assert set(startup) == {"dasp"}  # --tiny: every other stage in-process (quickstart_config.TINY)
    assert "(night_baseline) in-process" in out.stdout and "(dasp) on 2 Ray workers" in out.stdout and "teacher job (in-process)" in out.stdout
    assert results["total_s"] >= sum(results["timings_s"].values())  # the whole run, stages included
    assert f"total: {results['total_s']:.0f}s" in out.stdout
    assert "Ray start-up: " in out.stdout and f"dasp {startup['dasp']:.0f}s" in out.stdout

    client = mlflow.MlflowClient(f"sqlite:///{root / 'mlflow.db'}")
    exp = client.get_experiment_by_name("dasp-quickstart")
    runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    assert {"teacher-day", "dasp", "night-baseline", "teacher"} <= set(runs)
    dasp_run = runs["dasp"]
    assert {"train/loss_g", "train/loss_d", "val/abs_rel_60", "val/const_abs_rel_60", "val/log_corr",
            "val/spread", "val/saturated"} <= set(dasp_run.data.metrics)
    teacher_run = runs["teacher-day"]
    assert teacher_run.data.params["method.optim.batch_size"] == "2"
    assert "train/loss_geom" not in teacher_run.data.metrics  # the teacher is a Monodepth2
    assert any(a.path.endswith(".png") for a in client.list_artifacts(dasp_run.info.run_id, "depth"))
    # MLflow's final checkpoint is the run's, less the optimisers' state (runs resume from Ray's).
    logged = torch.load(mlflow.artifacts.download_artifacts(
        run_id=dasp_run.info.run_id, artifact_path="checkpoints/final/checkpoint.pt",
        tracking_uri=f"sqlite:///{root / 'mlflow.db'}", dst_path=str(tmp_path / "dl")), weights_only=True)
    kept = torch.load(root / "dasp" / "checkpoint.pt", weights_only=True)
    assert logged["step"] == kept["step"] and kept["opt_g"] is not None and logged["opt_g"] is None
    assert all(torch.equal(logged["depth_net"][k], v) for k, v in kept["depth_net"].items())

    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, stdin=subprocess.DEVNULL)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("reusing") >= 4  # data, teacher, DASP, baseline
    assert "Ray start-up: no stage ran on Ray this time (all reused)" in again.stdout
    assert "nothing to do" in again.stdout  # the priors
