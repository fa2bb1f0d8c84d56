"""`dasp tune` on a real local Ray (the session's 4 logical CPUs) and a real MLflow store.

The crafted space: a few training steps cannot separate real training settings here (val
abs_rel@60 stays at 0.799 +- 0.003 for lr 1e-8 .. 1.0, measured), so the space also chooses
``eval.min_depth``. The objective is a ratio to the constant-depth predictor on the same
pixels: with 0.001 (all pixels) the 4-step net scores 1.0014-1.0016 of the constant, with 20 m
(the far pixels only) 1.0105-1.0111 (measured, 2026-12-24). Those trials are clearly worse, and
ASHA must stop them. The search is seeded: Optuna's first trials are drawn at random from the
seed, the same every run.
"""

from __future__ import annotations

import glob
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
import yaml

from pipeline.config import ConfigError, load_job_config
from pipeline.tune.config import DEFAULT_SPACE, TuneConfig, load_tune_config
from pipeline.tune.search import run_tune
from tests.conftest import REPO_ROOT
from tests.pipeline.conftest import tiny_synthetic_config, write_search

pytestmark = pytest.mark.timeout(600)
STEPS = 4  # per trial; eval every 2 -> 2 Tune iterations


@pytest.fixture(scope="module")
def tiny_night(tmp_path_factory):
    """64x96 windows: one night training sequence, one val, one test (10 frames each)."""
    from pipeline.sources.synthetic import generate_dataset

    url = str(tmp_path_factory.mktemp("tune-data") / "synthetic")
    generate_dataset(tiny_synthetic_config(num_train_day_sequences=0, num_train_night_sequences=1), url,
                     progress=False)
    return url


def _children(tracking_uri: str, parent_id: str):
    client = mlflow.MlflowClient(tracking_uri)
    exp = client.get_experiment_by_name("tune-tests")
    return client.search_runs([exp.experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}'")


def _wait_cpus(target: float, timeout: float = 60) -> float:
    import ray

    deadline = time.time() + timeout
    while True:
        free = ray.available_resources().get("CPU", 0)
        if free >= target or time.time() > deadline:
            return free
        time.sleep(2)


# ---------------------------------------------------------------------------------------------


def test_bad_space_key_fails_before_ray_starts(tmp_path):
    path = write_search(tmp_path, "/nonexistent", f"sqlite:///{tmp_path}/m.db", "bad", 2,
                         space={"method.loss.lamda_photo": {"type": "uniform", "lower": 0.1, "upper": 1}})
    started = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "tune", "--config", str(path)],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "unknown key 'method.loss.lamda_photo'" in proc.stderr and "lambda_photo" in proc.stderr
    assert "Ray" not in proc.stdout + proc.stderr  # nothing started
    assert not (tmp_path / "searches").exists() and not (tmp_path / "m.db").exists()
    assert time.perf_counter() - started < 60

    # The same checks in-process, for a bound the job refuses and a section instead of a field.
    with pytest.raises(ConfigError, match=r"space\.method\.optim\.decay_factor: value 2\.0"):
        load_tune_config(path, ["space.method.loss.lamda_photo=null",
                                "space.method.optim.decay_factor={type: uniform, lower: 0.5, upper: 2.0}"])
    with pytest.raises(ConfigError, match="'method.optim' is a section"):
        load_tune_config(path, ["space.method.loss.lamda_photo=null",
                                "space.method.optim={type: uniform, lower: 0.5, upper: 0.9}"])
    with pytest.raises(ConfigError, match="'train.storage_path' is set by the search"):
        load_tune_config(path, ["space.method.loss.lamda_photo=null",
                                "space.train.storage_path={type: choice, values: [a]}"])


def test_default_search_config_is_the_issues_space():
    cfg = load_tune_config(os.path.join(REPO_ROOT, "jobs/configs/tune.yaml"))
    assert set(cfg.space) == set(DEFAULT_SPACE) == set(TuneConfig().space)
    assert cfg.base == os.path.join(REPO_ROOT, "jobs/configs/demo.yaml") and cfg.search == "optuna"
    for key, paper in [("lambda_photo", 0.7), ("lambda_smooth", 0.1), ("lambda_geom", 0.5), ("lambda_proj", 0.5)]:
        for c in (cfg, TuneConfig()):
            d = c.space[f"method.loss.{key}"]
            assert d.type == "loguniform" and d.lower < paper < d.upper


def test_search_stops_bad_trials_logs_parent_and_children_and_writes_best_yaml(
        ray_local, mlflow_store, tiny_night, tmp_path, capsys):
    import ray

    free_before = ray.available_resources().get("CPU", 0)
    cfg = load_tune_config(write_search(tmp_path, tiny_night, mlflow_store, "asha", 4))
    out = run_tune(cfg)
    printed = capsys.readouterr().out

    assert len(out.rows) == 4 and len({r.trial_id for r in out.rows}) == 4
    stopped = [r for r in out.rows if r.status == "stopped early"]
    completed = [r for r in out.rows if r.status == "completed"]
    assert stopped, "ASHA stopped no trial"
    assert all(r.step < STEPS and r.iterations == 1 for r in stopped)
    assert all(r.step == STEPS and r.iterations == 2 for r in completed)
    assert any(r.params["eval.min_depth"] == 20.0 for r in stopped)
    best = out.rows[0]
    assert best.params["eval.min_depth"] == 0.001 and best.status == "completed"
    assert out.best_trial == best.trial_id and best.score == min(r.score for r in out.rows)
    # One seed a trial: the objective is that seed's mean of its best and latest ratio to the constant.
    assert all(set(r.per_seed) == {0} and r.per_seed[0]["score"] == pytest.approx(r.score) for r in out.rows)
    assert best.per_seed[0]["score"] == pytest.approx(
        0.5 * (best.per_seed[0]["best_ratio"] + best.per_seed[0]["last_ratio"]))
    assert [h["step"] for h in best.history] == [2, 4]
    assert "best first" in printed and all(r.trial_id in printed for r in out.rows)
    # ASHA's killed trials gave their CPUs back.
    assert _wait_cpus(free_before) >= free_before
    # Single-worker trials trained in the trial's process (trial_in_process): no Ray Train run
    # folder; and a trial's checkpoints are Tune's, reported before the last step only (here, with
    # checkpoint_every = the last step, none), so the search folder holds no weights.
    assert not list((tmp_path / "searches" / "asha" / "trials").glob("*/checkpoint_*"))
    assert not list((tmp_path / "searches" / "asha").glob("_trial_*/checkpoint_*"))

    # best.yaml: a complete training config; the best trial's own config but for name, storage and workers.
    best_yaml = Path(out.best_yaml)
    assert best_yaml.parent == tmp_path / "searches" / "asha" and str(best_yaml) in printed
    job = load_job_config(best_yaml)
    assert job.name == "asha-best" and job.train.storage_path == str(tmp_path / "plain-runs")
    assert job.method.optim.lr_peak == pytest.approx(best.params["method.optim.lr_peak"], rel=1e-12)
    client = mlflow.MlflowClient(mlflow_store)
    (best_seed_run,) = _children(mlflow_store, best.run_id)
    trial_cfg = yaml.safe_load(Path(client.download_artifacts(best_seed_run.info.run_id, "config.yaml",
                                                               str(tmp_path))).read_text())
    mine = job.model_dump(mode="json")
    assert trial_cfg["name"] == f"asha-{best.trial_id}-s0"
    assert (trial_cfg["train"]["num_workers"], job.train.num_workers) == (0, 1)  # in the trial; best: Ray Train
    for d in (mine, trial_cfg):
        d.pop("name")
        assert d.pop("seed") == 0
        d["train"].pop("storage_path")
        d["train"].pop("num_workers")
    assert mine == trial_cfg

    # MLflow: one parent with the space, the best config and the plot; a child per trial.
    parent = client.get_run(out.parent_run_id)
    assert parent.info.status == "FINISHED" and parent.data.tags["dasp.tune_search"] == "asha"
    assert parent.data.params["space.method.optim.lr_peak"] == "loguniform(0.0001, 0.001)"
    assert parent.data.params["space.eval.min_depth"] == "choice([0.001, 20.0])"
    assert parent.data.metrics["best_objective"] == pytest.approx(best.score)
    assert parent.data.metrics["training_steps"] == sum(r.step for r in out.rows)
    assert parent.data.metrics["num_stopped_early"] == len(stopped)
    assert parent.data.tags["dasp.best_trial"] == best.trial_id
    arts = {a.path for a in client.list_artifacts(out.parent_run_id)}
    assert {"best.yaml", "tune.yaml", "trials.txt", "trials.json", "report.md", "plots"} <= arts
    assert "plots/trials.png" in [a.path for a in client.list_artifacts(out.parent_run_id, "plots")]
    report = json.loads((tmp_path / "searches" / "asha" / "trials.json").read_text())
    assert [t["trial_id"] for t in report["trials"]] == [r.trial_id for r in out.rows]
    assert report["cost"]["training_steps"] == sum(r.step for r in out.rows)
    (tmp_path / "dl").mkdir()
    assert load_job_config(client.download_artifacts(out.parent_run_id, "best.yaml", str(tmp_path / "dl"))) == job
    children = _children(mlflow_store, out.parent_run_id)
    assert len(children) == 4
    by_trial = {c.data.tags["dasp.tune_trial"]: c for c in children}
    assert set(by_trial) == {r.trial_id for r in out.rows}
    for r in out.rows:
        child = by_trial[r.trial_id]
        assert child.info.run_id == r.run_id and child.data.tags["dasp.tune_status"] == r.status
        assert child.info.status == ("KILLED" if r.status == "stopped early" else "FINISHED")
        assert child.data.params["eval.min_depth"] == str(r.params["eval.min_depth"])
        objective = [m.step for m in client.get_metric_history(r.run_id, "tune/objective")]
        assert objective == [2, 4][: r.iterations]
        (seed_run,) = _children(mlflow_store, r.run_id)  # the trial's one seed, a child of its run
        assert seed_run.data.params["train.num_workers"] == "0"  # trained in the trial's own process
        assert seed_run.info.status == child.info.status
        # Every trial's points up to its last report, stopped ones too (Tune stops a trial inside
        # its report: a flush after the report lost them).
        steps = [m.step for m in client.get_metric_history(seed_run.info.run_id, "train/loss_self")]
        assert max(steps) == r.step, (r.trial_id, r.status, steps)


def _finished_trials(folder: Path) -> set[str]:
    done = set()
    for f in glob.glob(str(folder / "experiment_state-*.json")):
        try:
            state = json.loads(Path(f).read_text())
        except (OSError, ValueError):
            continue  # being written
        for trial_json, _ in state.get("trial_data", []):
            trial = json.loads(trial_json)
            if trial.get("status") == "TERMINATED":
                done.add(trial["trial_id"])
    return done


def test_killed_search_resumes_with_every_trial_once(ray_local, mlflow_store, tiny_night, tmp_path):
    import ray

    n = 2
    # On Ray Train (TorchTrainer worker groups), the path of workers_per_trial >= 2. One trial
    # at a time: the first finishes alone (two at once took 42 s each, mostly start-up on the
    # 2 cores) and the kill comes before the second has finished (asserted below), so the
    # resumed search has one finished trial to keep and one to run.
    path = write_search(tmp_path, tiny_night, mlflow_store, "resume", n, trial_in_process=False,
                        max_concurrent_trials=1)
    folder = tmp_path / "searches" / "resume"
    address = ray.get_runtime_context().gcs_address
    log = open(tmp_path / "first.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "tune", "--config", str(path),
                             "--address", address], cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 300
        # Finished on disk: TERMINATED in the experiment state *and* its results flushed. A kill
        # between the two left a trial TERMINATED with an empty result.json, which the resumed
        # search rightly ran again (seen once in CI, 2026-12-15).
        while not (_finished_trials(folder) and all(_result_lines(folder, t) for t in _finished_trials(folder))):
            assert proc.poll() is None, (tmp_path / "first.log").read_text()[-3000:]
            assert time.time() < deadline, "no trial finished in 300 s"
            time.sleep(1)
        proc.send_signal(signal.SIGKILL)  # as a crash: no chance to tidy up
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    finished = _finished_trials(folder)
    assert len(finished) < n, "the search ended before it could be killed"
    lines_before = {t: _result_lines(folder, t) for t in finished}

    cfg = load_tune_config(path)
    with pytest.raises(ConfigError, match="already holds a search"):
        run_tune(cfg)
    out = run_tune(cfg, resume=True)

    ids = [r.trial_id for r in out.rows]
    assert len(ids) == n and len(set(ids)) == n and finished <= set(ids)
    assert all(r.status in ("completed", "stopped early") for r in out.rows)
    for t in finished:  # not run again
        assert _result_lines(folder, t) == lines_before[t]
    children = _children(mlflow_store, out.parent_run_id)
    assert sorted(c.data.tags["dasp.tune_trial"] for c in children) == sorted(ids)
    runs = mlflow.MlflowClient(mlflow_store).search_runs(
        [children[0].info.experiment_id], filter_string="tags.`dasp.tune_search` = 'resume'")
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    assert [p.info.run_id for p in parents] == [out.parent_run_id] and parents[0].info.status == "FINISHED"
    assert len(runs) == 2 * n + 1  # the parent, and each trial's run with its one seed's training
    assert load_job_config(out.best_yaml).name == "resume-best"
    # The trials ran on Ray Train (PlacementGroupCleaner found the cluster): its run folders exist.
    assert list((folder / "trials").glob("*/checkpoint_*"))


def _result_lines(folder: Path, trial_id: str) -> int:
    (trial_dir,) = glob.glob(str(folder / f"_trial_{trial_id}_*"))
    return len(Path(trial_dir, "result.json").read_text().splitlines())


def _history(tracking_uri: str, run_id: str, key: str) -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in mlflow.MlflowClient(tracking_uri).get_metric_history(run_id, key)]


def test_two_seeds_a_trial_report_their_mean_and_each_trains_as_alone(ray_local, mlflow_store, tiny_night, tmp_path):
    """One config on seeds 0 and 1, trained in turns in the trial's process: Tune gets their
    mean at each evaluation, the trial's run has one child run per seed, and each seed's
    training equals that seed trained alone, step for step: the turns leave no trace."""
    from pipeline.train.driver import train
    from pipeline.tune.config import base_job, trial_job

    path = write_search(tmp_path, tiny_night, mlflow_store, "seeds", 1, seeds_per_trial=2,
                        space={"method.optim.lr_peak": {"type": "loguniform", "lower": 1e-4, "upper": 1e-3}})
    cfg = load_tune_config(path)
    (row,) = run_tune(cfg).rows
    assert row.status == "completed" and set(row.per_seed) == {0, 1}
    assert row.score == pytest.approx(0.5 * (row.per_seed[0]["score"] + row.per_seed[1]["score"]))
    assert [h["step"] for h in row.history] == [2, 4]
    assert all(h["objective"] == pytest.approx(0.5 * (h["seed0/score"] + h["seed1/score"])) for h in row.history)
    seed_runs = {int(c.data.params["seed"]): c for c in _children(mlflow_store, row.run_id)}
    assert set(seed_runs) == {0, 1}
    assert seed_runs[0].data.tags["mlflow.runName"].endswith("-s0")
    # --report-only rebuilds the same report from the folder alone, training nothing.
    report = tmp_path / "searches" / "seeds" / "report.md"
    report.unlink()
    (again,) = run_tune(cfg, report_only=True).rows
    assert report.exists() and (again.trial_id, again.score, again.per_seed) == (row.trial_id, row.score, row.per_seed)
    base = base_job(cfg).resolved().model_dump(mode="json")
    for seed in (0, 1):
        alone = trial_job(cfg, base, row.params, "alone", str(tmp_path / "alone"), seed=seed)
        result = train(alone.model_copy(update={"name": f"alone-s{seed}"}))
        for key in ("val/abs_rel_60", "train/loss_self", "train/loss_smooth"):
            assert _history(mlflow_store, seed_runs[seed].info.run_id, key) == \
                _history(mlflow_store, result.run_id, key), (seed, key)


def test_pbt_exploit_is_logged_and_the_member_trains_on_at_its_new_rate(ray_local, mlflow_store, tiny_night,
                                                                         tmp_path):
    """Two PBT members (synch: both wait at step 2). The worse one copies the better one's
    checkpoint and resamples its values: its run records the exploit (from which trial, which
    values), and it trains on at its own new learning rate, not the copied optimiser's."""
    space = {"method.optim.lr_peak": {"type": "loguniform", "lower": 1e-4, "upper": 1e-3},
             "eval.min_depth": {"type": "choice", "values": [0.001, 20.0]}}
    path = write_search(tmp_path, tiny_night, mlflow_store, "pbt", 2, space=space, scheduler="pbt", search="random",
                        pbt={"perturbation_interval": 1, "quantile_fraction": 0.5, "resample_probability": 1.0,
                             "synch": True})
    out = run_tune(load_tune_config(path, ["job.train.checkpoint_every=2"]))

    assert len(out.rows) == 2 and all(r.status == "completed" and r.step == STEPS for r in out.rows)
    client = mlflow.MlflowClient(mlflow_store)
    runs = {r.trial_id: client.get_run(r.run_id) for r in out.rows}
    exploited = [t for t, run in runs.items() if any(k.startswith("dasp.pbt_exploit") for k in run.data.tags)]
    assert len(exploited) == 1, {t: run.data.tags for t, run in runs.items()}
    (loser,) = exploited
    (winner,) = set(runs) - {loser}
    (tag,) = [v for k, v in runs[loser].data.tags.items() if k.startswith("dasp.pbt_exploit")]
    assert tag.startswith(f"from trial {winner} at step 2: ") and "lr_peak" in tag
    # Warm-up 0 and no decay: the rate logged after the exploit is the member's final lr_peak.
    lr_new = next(r.params["method.optim.lr_peak"] for r in out.rows if r.trial_id == loser)
    lr_winner = next(r.params["method.optim.lr_peak"] for r in out.rows if r.trial_id == winner)
    assert lr_new != pytest.approx(lr_winner)
    (seed_run,) = _children(mlflow_store, runs[loser].info.run_id)
    assert dict(_history(mlflow_store, seed_run.info.run_id, "train/lr"))[STEPS] == pytest.approx(lr_new, rel=1e-9)
