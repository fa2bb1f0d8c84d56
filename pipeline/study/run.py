"""The quality study (issue 9): does *this implementation* show the paper's effects?

``dasp study --config benchmarks/studies/X.yaml [--rerun] [key=value ...]`` (or
``python benchmarks/study.py ...``) runs, in order:

1. **Data**: the synthetic day/night benchmark (or an existing window dataset), a day teacher
   trained on it (stage ``day``) and the teacher's prior shards. Each is reused when complete.
2. **Rows x seeds**: every row is a set of ``JobConfig`` overrides on one base config (the
   ablation switches, ``T``, stage ``night_baseline``), trained for the same step budget, then
   evaluated on the night *test* split. A row of ``kind: teacher`` evaluates the day teacher on
   night instead (it is trained once, so it has one "seed"). Validation metrics are logged
   during training; nothing is selected on the test split (the tables report each run's best
   checkpoint on validation, the final one beside it).
   A row x seed is finished when its result JSON exists (written atomically after the
   evaluation) with the same config fingerprint; a re-run reuses it (``--rerun`` redoes all).
3. **Report** in the output folder: ``tables.md`` / ``tables.json`` (Tables I, II and III,
   mean +- std over seeds), ``val_curve.png`` (validation abs_rel@60 vs step per row, from the
   MLflow metric history) and ``grid.png`` (the same test frames for every row).

Everything goes to one MLflow experiment; every run is tagged ``dasp.study``,
``dasp.study_row`` and ``dasp.seed``.

Where: ``runner.kind: local`` trains in-process (``train.num_workers=0``), optionally
``runner.parallel`` row x seeds at once as separate processes; ``runner.kind: submit`` writes one
job YAML per row x seed and the ``dasp submit train`` / ``dasp submit eval`` command lines
(``submit.sh``), runs them when ``runner.execute`` is true, and reads the test metrics back
from MLflow (the cluster's tracking server) by run name.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shlex
import shutil
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import torch
import yaml

from dasp.inference import DepthPredictor
from pipeline import storage, tracking
from pipeline.config import ConfigError, JobConfig
from pipeline.evaluate import evaluate_checkpoint, evaluate_predictions
from pipeline.shards import eval_loader
from pipeline.sources.synthetic import SyntheticConfig, generate_dataset
from pipeline.study.config import RowConfig, Study, StudyConfig
from pipeline.study.report import METRICS, write_report
from pipeline.teacher import job as teacher_mod
from pipeline.train.driver import train

# ---------------------------------------------------------------------------------------------
# Stage 1: data, teacher, priors
# ---------------------------------------------------------------------------------------------


def prepare(study: Study) -> None:
    c = study.cfg
    tracking.setup(study.tracking_uri, study.experiment)  # the driver creates db + experiment first
    needs_priors = any(r.kind == "train" and study.job(r, s).stage == "dasp"
                       for r in c.rows for s in study.seeds_for(r))
    if not c.data.windows_url:
        height, width = study.size()
        syn = SyntheticConfig.model_validate({"height": height, "width": width, **c.data.synthetic})
        manifest = Path(study.windows_url) / "manifest.json"
        if manifest.exists():
            made_by = json.loads(manifest.read_text()).get("config") or {}
            wanted = syn.model_dump(mode="json")
            differ = sorted(k for k in wanted if k != "num_workers" and k in made_by and made_by[k] != wanted[k])
            if differ:
                raise ConfigError(f"{study.windows_url} was made with other synthetic settings ({', '.join(differ)});"
                                  f" delete it or set data.root to another folder")
            print(f"[study] reusing data {study.windows_url}", flush=True)
        else:
            print(f"[study] generating synthetic data -> {study.windows_url}", flush=True)
            generate_dataset(syn, study.windows_url)
    if not c.data.teacher_checkpoint and not Path(study.teacher_ckpt).exists():
        print(f"[study] training the day teacher ({c.data.teacher_steps} steps)", flush=True)
        job = study.teacher_job()
        if c.runner.kind != "local":
            job = job.model_copy(update={"train": job.train.model_copy(update={"num_workers": 0})})
        result = train(job)
        final = Path(study.teacher_ckpt)
        final.parent.mkdir(parents=True, exist_ok=True)
        storage.place_local_file(result.checkpoint_path, final)
        _tag_run(study, result.run_id, "day-teacher", 0)
    if needs_priors and not c.data.prior_url:
        write_priors_in_process(study.windows_url, study.teacher_ckpt, study.prior_url,
                                study.tracking_uri, study.experiment, c.runner.torch_threads)


def write_priors_in_process(windows_url: str, checkpoint: str, out_url: str, tracking_uri: str,
                            experiment: str, torch_threads: int = 1) -> dict:
    """The teacher job with ``executor: local``: on a 2-core machine ``ray.init`` alone costs
    4-11 s and 1-2 GB, more than the priors of a small study."""
    cfg = teacher_mod.TeacherConfig(windows_url=windows_url, checkpoint=checkpoint, out_url=out_url,
                                    torch_threads=torch_threads, overwrite=True, executor="local",
                                    tracking={"tracking_uri": tracking_uri, "experiment": experiment})
    return teacher_mod.run_teacher(cfg)


def _tag_run(study: Study, run_id: str | None, row: str, seed: int) -> None:
    logger = tracking.RunLogger(study.tracking_uri, run_id, enabled=bool(run_id))
    for k, v in {"dasp.study": study.cfg.name, "dasp.study_row": row, "dasp.seed": str(seed)}.items():
        logger.tag(k, v)


# ---------------------------------------------------------------------------------------------
# Stage 2: one row x seed
# ---------------------------------------------------------------------------------------------


def run_unit(study: Study, row: RowConfig, seed: int, rerun: bool = False) -> dict:
    """Train + evaluate one row x seed locally (or evaluate the teacher); write its result JSON."""
    torch.set_num_threads(study.cfg.runner.torch_threads)
    t0 = time.perf_counter()
    ev = study.eval_job()

    def evaluate(checkpoint: str, logger: tracking.RunLogger, steps: int):
        """Validation (the training curve's sample cap), night test and day test (the domain gap)."""
        val = _evaluate_val(checkpoint, study.windows_url, ev)
        test = evaluate_checkpoint(checkpoint, study.windows_url, ev.data.test_split, ev.eval)
        day_eval = ev.eval.model_copy(update={"num_pictures": 0})
        test_day = evaluate_checkpoint(checkpoint, study.windows_url, ev.data.test_split, day_eval, domain="day")
        print(test.table(f"{row.label or row.name} (seed {seed}, test)"), flush=True)
        for key, value in {"dasp.study": study.cfg.name, "dasp.study_row": row.name, "dasp.seed": str(seed)}.items():
            logger.tag(key, value)
        logger.metrics({f"test/{k}": v for k, v in test.flat_metrics().items()}, step=steps)
        logger.metrics({f"test_day/{k}": v for k, v in test_day.flat_metrics().items()}, step=steps)
        if row.kind == "teacher":
            logger.metrics({f"val/{k}": v for k, v in val.flat_metrics().items()}, step=0)
        logger.text(test.to_json(), "study/test_metrics.json")
        if test.picture is not None:
            logger.image(test.picture, "depth/test.png")
        logger.flush()
        return val, test, test_day

    if row.kind == "teacher":
        checkpoint, train_metrics, steps, t_train = study.teacher_ckpt, {}, 0, 0.0
        final_checkpoint = checkpoint
        spec = tracking.RunSpec(
            f"{study.cfg.name}-{row.name}-s{seed}", f"study/{study.cfg.name}/{row.name}/{seed}",
            params={"checkpoint": checkpoint, "data": study.windows_url}, tags={"stage": "eval"},
            resume=not rerun, datasets=[(study.windows_url, "evaluation")],
            description=f"Study {study.cfg.name}: the day teacher {checkpoint}, evaluated on day and night.")
        with tracking.run(study.tracking_uri, study.experiment, spec) as logger:
            val, test, test_day = evaluate(checkpoint, logger, steps)
        run_id = logger.run_id
    else:
        job = study.job(row, seed)
        run_dir = Path(job.train.storage_path) / job.name
        if rerun and run_dir.exists():
            shutil.rmtree(run_dir)  # a re-run starts over instead of resuming the old checkpoint
        if rerun:
            job = job.model_copy(update={"train": job.train.model_copy(update={"resume": False})})
        print(f"[study] {row.name} seed {seed}: training {job.stage} for {job.train.max_steps} steps", flush=True)
        result = train(job)
        # A trained row reports its best checkpoint on validation (docs/DESIGN.md), the final one beside it.
        checkpoint, run_id, train_metrics = (result.best_checkpoint_path or result.checkpoint_path,
                                             result.run_id, result.metrics)
        final_checkpoint = result.checkpoint_path
        steps = int(job.train.max_steps or (result.metrics or {}).get("step") or 0)
        t_train = time.perf_counter() - t0
        # The test metrics join the (finished) training run, at its last step.
        val, test, test_day = evaluate(checkpoint, tracking.RunLogger(study.tracking_uri, run_id, enabled=bool(run_id)),
                                       steps)
    res = {
        "study": study.cfg.name, "row": row.name, "seed": seed, "kind": row.kind,
        "fingerprint": study.fingerprint(row, seed), "run_id": run_id, "checkpoint": checkpoint,
        "final_checkpoint": final_checkpoint,
        "steps": steps, "seconds": time.perf_counter() - t0, "train_seconds": t_train,
        "test": {f"{c:g}": m for c, m in test.metrics.items()}, "test_count": test.count,
        "test_health": test.health,
        "test_day": {f"{c:g}": m for c, m in test_day.metrics.items()}, "test_day_count": test_day.count,
        "test_day_health": test_day.health,
        "val": {f"{c:g}": m for c, m in val.metrics.items()}, "val_count": val.count,
        "final_train_metrics": {k: v for k, v in (train_metrics or {}).items() if isinstance(v, (int, float))},
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    if row.kind != "teacher":  # the final checkpoint beside the reported best: what the rule saves
        res["test_final"] = _final_test(study, res)
    storage.atomic_write_bytes(str(study.result_path(row.name, seed)), json.dumps(res, indent=2).encode())
    return res


def _final_test(study: Study, res: dict) -> dict:
    """A row file's final checkpoint's night test metrics per cap, as the file stores its
    reported one's (the same where the final checkpoint is the reported one)."""
    if res["final_checkpoint"] == res["checkpoint"]:
        return res["test"]
    ev = study.eval_job()
    test = evaluate_checkpoint(res["final_checkpoint"], study.windows_url, ev.data.test_split,
                               ev.eval.model_copy(update={"num_pictures": 0}))
    return {f"{c:g}": m for c, m in test.metrics.items()}


def score_final_checkpoints(study: Study) -> int:
    """Give the finished row files that lack it (written before the study scored final
    checkpoints) their final checkpoint's night test metrics, where that checkpoint is still on
    disk; each file rewritten whole. Returns how many."""
    todo = [(row, seed, res) for row in study.cfg.rows if row.kind != "teacher" for seed in study.seeds_for(row)
            if (res := study.load_result(row, seed)) is not None and "test_final" not in res
            and Path(res.get("final_checkpoint") or "").is_file()]
    if todo:
        print(f"[study] scoring the final checkpoints of {len(todo)} finished row x seeds on night test", flush=True)
    for row, seed, res in todo:
        res["test_final"] = _final_test(study, res)
        storage.atomic_write_bytes(str(study.result_path(row.name, seed)), json.dumps(res, indent=2).encode())
    return len(todo)


def _evaluate_val(checkpoint: str, url: str, ev: JobConfig):
    predictor = DepthPredictor.load(checkpoint, device="cpu")
    loader = eval_loader(url, split=ev.data.val_split, batch_size=ev.eval.batch_size, domain="night")
    return evaluate_predictions(lambda x: predictor(x)[0], loader, ev.eval, max_samples=ev.eval.max_val_samples)


def _unit_in_child(cfg_json: str, config_dir: str, row: str, seed: int, rerun: bool) -> dict:
    study = Study(StudyConfig.model_validate_json(cfg_json), config_dir)
    return run_unit(study, study.row(row), seed, rerun)


def run_local(study: Study, todo: list[tuple[RowConfig, int]], rerun: bool) -> None:
    if study.cfg.runner.parallel <= 1 or len(todo) <= 1:
        for row, seed in todo:
            run_unit(study, row, seed, rerun)
        return

    os.environ.setdefault("OMP_NUM_THREADS", str(study.cfg.runner.torch_threads))
    cfg_json = study.cfg.model_dump_json()
    with ProcessPoolExecutor(study.cfg.runner.parallel, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(_unit_in_child, cfg_json, str(study.config_dir), r.name, s, rerun): (r.name, s)
                   for r, s in todo}
        errors = []
        for f in as_completed(futures):
            try:
                f.result()
            except Exception as err:  # finish the others; report every failure at the end
                errors.append(f"{futures[f]}: {err!r}")
                print(f"[study] {futures[f]} failed: {err!r}", file=sys.stderr, flush=True)
        if errors:
            raise RuntimeError("study rows failed:\n  " + "\n  ".join(errors))


# -- the cluster runner --------------------------------------------------------------------------


def submit_commands(study: Study, row: RowConfig, seed: int, job_yaml: str) -> list[list[str]]:
    """The ``dasp submit`` command lines for one row x seed (train, then test evaluation)."""
    r = study.cfg.runner
    addr = ["--address", r.address] if r.address else []
    name = f"{study.cfg.name}-{row.name}-s{seed}"
    cmds = []
    if row.kind == "train":
        job = study.job(row, seed)
        cmds.append(["dasp", "submit", "train", *addr, "--config", job_yaml, "--follow", *r.submit_args])
        # The run folder of the job on the cluster's storage; `dasp eval` takes a folder holding
        # checkpoint.pt (untested against a live cluster: see the module docstring).
        checkpoint = f"{job.train.storage_path.rstrip('/')}/{job.name}"
    else:
        checkpoint = study.teacher_ckpt
    cmds.append(["dasp", "submit", "eval", *addr, "--config", job_yaml, "--checkpoint", checkpoint,
                 "--data", study.windows_url, "--split", "test", "--name", f"{name}-test", "--follow",
                 *r.submit_args])
    return cmds


def run_submit(study: Study, todo: list[tuple[RowConfig, int]]) -> None:
    """Write job YAMLs + submit.sh; with ``runner.execute``, run them and collect from MLflow."""
    lines = ["#!/bin/sh", "# written by `dasp study` (runner: submit)", "set -e"]
    plan = []
    for row, seed in todo:
        job = study.eval_job() if row.kind == "teacher" else study.job(row, seed)
        path = study.out / "jobs" / f"{row.name}-s{seed}.yaml"
        storage.atomic_write_bytes(str(path), yaml.safe_dump(job.model_dump(mode="json"), sort_keys=False).encode())
        cmds = submit_commands(study, row, seed, str(path))
        lines += [shlex.join(c) for c in cmds]
        plan.append((row, seed, cmds))
    script = study.out / "submit.sh"
    storage.atomic_write_bytes(str(script), ("\n".join(lines) + "\n").encode())
    print(f"[study] wrote {script} ({len(plan)} row x seeds)", flush=True)
    if not study.cfg.runner.execute:
        return
    for row, seed, cmds in plan:
        for c in cmds:
            subprocess.run(c, check=True)
        res = collect_from_mlflow(study, row, seed)
        storage.atomic_write_bytes(str(study.result_path(row.name, seed)), json.dumps(res, indent=2).encode())


def collect_from_mlflow(study: Study, row: RowConfig, seed: int) -> dict:
    client = tracking.client(study.tracking_uri)
    exp = client.get_experiment_by_name(study.experiment)
    name = f"{study.cfg.name}-{row.name}-s{seed}"
    found = client.search_runs([exp.experiment_id], filter_string=f"attributes.run_name = '{name}-test'",
                               order_by=["attributes.start_time DESC"], max_results=1)
    if not found:
        raise RuntimeError(f"no MLflow run {name}-test in {study.experiment}")
    m = found[0].data.metrics
    train_runs = client.search_runs([exp.experiment_id], filter_string=f"attributes.run_name = '{name}'",
                                    order_by=["attributes.start_time DESC"], max_results=1)
    run_id = train_runs[0].info.run_id if train_runs else None
    _tag_run(study, run_id, row.name, seed)
    _tag_run(study, found[0].info.run_id, row.name, seed)
    test = {cap: {k: m.get(f"test/{k}_{cap}") for k in METRICS} for cap in ("40", "60")}
    return {"study": study.cfg.name, "row": row.name, "seed": seed, "kind": row.kind,
            "fingerprint": study.fingerprint(row, seed), "run_id": run_id, "checkpoint": None,
            "steps": study.steps(), "test": test, "val": {}, "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------


def run_study(cfg: StudyConfig, config_dir: str | os.PathLike | None = None, rerun: bool = False,
              report_only: bool = False, only_rows: list[str] | None = None) -> dict:
    """Run (or complete) the study, then write the report from every finished row file.
    ``only_rows``: train only these rows now (the others stay as they are). Returns the tables dict."""
    study = Study(cfg, config_dir)
    unknown = sorted(set(only_rows or []) - {r.name for r in cfg.rows})
    if unknown:
        raise ConfigError(f"--rows names rows that are not in study {cfg.name}: {', '.join(unknown)} "
                          f"(rows: {', '.join(r.name for r in cfg.rows)})")
    study.out.mkdir(parents=True, exist_ok=True)
    storage.atomic_write_bytes(str(study.out / "study.yaml"),
                               yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False).encode())
    if not report_only:
        for row in cfg.rows:  # every row's config is valid before anything starts
            for seed in study.seeds_for(row):
                study.fingerprint(row, seed)
        prepare(study)
        todo, reused = [], []
        for seed in study.all_seeds():  # seed-major: a cut-short study has every row for the first seeds
            for row in cfg.rows:
                if seed not in study.seeds_for(row) or (only_rows and row.name not in only_rows):
                    continue
                if not rerun and study.load_result(row, seed) is not None:
                    reused.append(f"{row.name}/s{seed}")
                else:
                    todo.append((row, seed))
        if reused:
            print(f"[study] reusing {len(reused)} finished row x seeds: {', '.join(reused)}", flush=True)
        print(f"[study] {len(todo)} row x seeds to run", flush=True)
        if todo:
            if cfg.runner.kind == "local":
                run_local(study, todo, rerun)
            else:
                run_submit(study, todo)
        score_final_checkpoints(study)
    return write_report(study)
