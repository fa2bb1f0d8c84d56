"""After a search (or, with ``dasp tune --report-only``, during one): every trial with its
per-seed scores and history, the parallel-coordinates figure, each key's importance (Optuna's
fANOVA), the cost (training steps and trial-seconds), and ``best.yaml`` (the winner as a complete
training config). Written beside the search, into ``report_dir`` when set, and to the MLflow
parent run.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import platform
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from pipeline import storage, tracking
from pipeline.config import dump_yaml
from pipeline.tune.config import TuneConfig, best_job, decode_choice, trial_run_key
from pipeline.tune.objective import OBJECTIVE

MIN_TRIALS_FOR_IMPORTANCE = 6  # fANOVA fits a random forest to the trials' values


@dataclass
class TrialRow:
    trial_id: str
    status: str  # completed | stopped early | unfinished | errored
    iterations: int
    step: int
    score: float  # the objective at the trial's last report (what ranks the trials)
    params: dict
    per_seed: dict = field(default_factory=dict)  # seed -> {score, best_ratio, last_ratio} at the last report
    history: list = field(default_factory=list)  # every report: {step, objective, timestamp, seed<N>/score ...}
    seconds: float = 0.0  # the trial's training time (Tune's time_total_s)
    run_id: str | None = None  # the trial's MLflow run (its seeds' trainings are its children)


@dataclass
class TuneOutcome:
    search_dir: str
    best_yaml: str | None
    best_trial: str | None
    best_value: float | None
    parent_run_id: str | None
    rows: list[TrialRow] = field(default_factory=list)


def _finite(value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return float("nan")
    return value if math.isfinite(value) else float("nan")


def _statuses(folder: str) -> dict[str, str]:
    """Tune's status of every trial (TERMINATED, RUNNING, ERROR ...), read from the experiment state."""
    from ray.tune import ExperimentAnalysis

    try:
        return {t.trial_id: t.status for t in ExperimentAnalysis(folder).trials}
    except (OSError, ValueError):
        return {}


def trial_rows(cfg: TuneConfig, grid, steps: int, seeds: list[int], folder: str, tracking_uri: str | None,
               experiment: str) -> list[TrialRow]:
    statuses = _statuses(folder)
    exp_id = tracking.setup(tracking_uri, experiment).experiment_id if tracking_uri else None
    rows = []
    for result in grid:
        metrics = result.metrics or {}
        if result.config is None and not metrics:  # created just before a stop: it never started
            continue
        trial_id = metrics.get("trial_id") or Path(result.path).name
        sample = {k: decode_choice((result.config or {}).get(k)) for k in cfg.space}
        step = int(metrics.get("step", 0))
        if result.error:
            status = "errored"
        elif statuses.get(trial_id, "TERMINATED") != "TERMINATED":
            status = "unfinished"
        else:
            status = "completed" if step >= steps else "stopped early"
        per_seed = {s: {k: _finite(metrics.get(f"seed{s}/{k}")) for k in ("score", "best_ratio", "last_ratio")}
                    for s in seeds}
        history = []
        frame = result.metrics_dataframe
        if frame is not None and OBJECTIVE in frame:
            keep = ["step", OBJECTIVE] + (["timestamp"] if "timestamp" in frame else []) + [c for c in frame.columns if c.startswith("seed") and
                                          c.rsplit("/", 1)[-1] in ("score", "val_spread")]
            history = [{k: _finite(v) for k, v in rec.items()} for rec in frame[keep].to_dict("records")]
        run_id = tracking.find_run(tracking_uri, exp_id, trial_run_key(experiment, folder, trial_id)) \
            if exp_id else None
        rows.append(TrialRow(trial_id, status, int(metrics.get("training_iteration", 0)), step,
                             _finite(metrics.get(OBJECTIVE)), sample, per_seed, history,
                             float(metrics.get("time_total_s", 0.0)), run_id))
    rows.sort(key=lambda r: (math.isnan(r.score), r.score))
    return rows


def progress(rows: list[TrialRow], eval_every: int, num_seeds: int) -> list[dict]:
    """The search's best objective against the training steps it had spent: every report in
    the order Tune received it (its ``timestamp``), each counting ``eval_every`` steps on each
    of ``num_seeds`` seeds (also right for a PBT member that restarted from another's
    checkpoint), and after it the best of the trials' latest objectives (what the final
    ranking uses). Reports without a timestamp (a report written before it was kept) are left out."""
    reports = sorted((h["timestamp"], r.trial_id, h[OBJECTIVE]) for r in rows for h in r.history
                     if math.isfinite(h.get("timestamp", float("nan"))))
    latest: dict[str, float] = {}
    curve = []
    for n, (_, trial, value) in enumerate(reports, start=1):
        if math.isfinite(value):
            latest[trial] = value
        best = min(latest.items(), key=lambda kv: kv[1]) if latest else (None, float("nan"))
        curve.append({"training_steps": n * eval_every * num_seeds, "best": best[1], "best_trial": best[0]})
    return curve


def best_at(curve: list[dict], training_steps: int) -> dict | None:
    """The last point of ``curve`` at or under ``training_steps`` (a search compared at equal steps)."""
    within = [p for p in curve if p["training_steps"] <= training_steps]
    return within[-1] if within else None


def plot_progress(curves: dict[str, list[dict]], steps: int, path: str) -> None:
    """The best objective so far against training steps (in full runs of ``steps`` steps), one
    line per search: two searches compared at equal steps share the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    for name, curve in curves.items():
        if curve:
            ax.step([p["training_steps"] / steps for p in curve], [p["best"] for p in curve], where="post",
                    label=f"{name} (best {curve[-1]['best']:.3f} at {curve[-1]['training_steps']} steps)")
    ax.set_xlabel(f"training steps spent, in full runs ({steps} steps, every seed counted)")
    ax.set_ylabel(f"best trial's {OBJECTIVE}\n(its latest report)")
    ax.set_title("The search's best against its cost (validation; lower is better)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def tag_children(rows: list[TrialRow], uri: str, name: str) -> None:
    """Tag the trials' runs; close the runs (the trial's and its seeds') of trials that ASHA
    stopped or that a kill cut short (their train() never returned)."""
    client = tracking.client(uri)
    for r in rows:
        if not r.run_id:
            continue
        client.set_tag(r.run_id, "dasp.tune_status", r.status)
        seed_runs = client.search_runs([client.get_run(r.run_id).info.experiment_id],
                                       filter_string=f"tags.`mlflow.parentRunId` = '{r.run_id}'")
        for run in [client.get_run(r.run_id), *seed_runs]:
            client.set_tag(run.info.run_id, "dasp.tune_trial", r.trial_id)
            client.set_tag(run.info.run_id, "dasp.tune_search", name)
            # Tune may stop a trial's actor during its tear-down, after the last step was reported;
            # the stop can then surface in train() as an exception of Ray's, closing the run FAILED
            # before it could record dasp.error (seen once in 2 runs of test_tune). A run that
            # recorded no error is closed by its row's status.
            unexplained_failure = run.info.status == "FAILED" and "dasp.error" not in run.data.tags
            if run.info.status in ("RUNNING", "KILLED") or unexplained_failure:
                final = {"stopped early": "KILLED", "completed": "FINISHED", "unfinished": "KILLED"}.get(
                    r.status, "FAILED")
                client.set_terminated(run.info.run_id, status=final)


def _value(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else json.dumps(v) if isinstance(v, list) else str(v)


def format_table(rows: list[TrialRow], keys: list[str], seeds: list[int]) -> str:
    short = [k.rsplit(".", 1)[-1] for k in keys]
    head = ["trial", "status", "evals", "step", OBJECTIVE, *[f"seed{s}" for s in seeds], *short]
    lines = [head]
    for r in rows:
        lines.append([r.trial_id, r.status, str(r.iterations), str(r.step), f"{r.score:.4f}",
                      *[f"{r.per_seed.get(s, {}).get('score', float('nan')):.3f}" for s in seeds],
                      *[_value(r.params.get(k)) for k in keys]])
    widths = [max(len(row[i]) for row in lines) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in lines)


def _axis_position(cfg: TuneConfig, key: str, value) -> float:
    d = cfg.space[key]
    if d.type == "choice":
        enc = [json.dumps(v, sort_keys=True) for v in d.values]
        mine = json.dumps(value, sort_keys=True)
        return enc.index(mine) / max(1, len(enc) - 1) if mine in enc else 0.5
    num, lo, hi = float(value[0] if isinstance(value, list) else value), d.lower, d.upper
    if d.type == "loguniform":
        num, lo, hi = math.log(num), math.log(lo), math.log(hi)
    return (num - lo) / (hi - lo)


def plot_trials(rows: list[TrialRow], cfg: TuneConfig, path: str) -> None:
    """Parallel coordinates of the sampled values (each axis scaled to its range), coloured by the objective."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(cfg.space)
    scored = [r for r in rows if not math.isnan(r.score)]
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * (len(keys) + 1)), 4.2), dpi=110)
    if scored:
        vals = np.array([r.score for r in scored])
        norm = matplotlib.colors.Normalize(vals.min(), vals.max() if vals.max() > vals.min() else vals.min() + 1e-9)
        cmap = matplotlib.colormaps["viridis_r"]
        for r in sorted(scored, key=lambda t: -t.score):
            y = [_axis_position(cfg, k, r.params.get(k)) for k in keys]
            y.append((r.score - vals.min()) / max(vals.max() - vals.min(), 1e-12))
            ax.plot(range(len(keys) + 1), y, color=cmap(norm(r.score)), lw=2.5 if r is scored[0] else 1.2,
                    alpha=0.9, ls="-" if r.status == "completed" else "--")
        fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=OBJECTIVE)
    ax.set_xticks(range(len(keys) + 1))
    labels = [f"{k.rsplit('.', 1)[-1]}\n{cfg.space[k].describe()}" for k in keys]
    ax.set_xticklabels(labels + [OBJECTIVE], rotation=25, ha="right", fontsize=7)
    ax.set_yticks([0, 1])
    ax.set_yticklabels(["low", "high"])
    ax.set_title(f"{cfg.name}: {len(rows)} trials (dashed: stopped early or unfinished; thick: best)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def importance(rows: list[TrialRow], cfg: TuneConfig) -> tuple[dict[str, float], str]:
    """Each key's share of the objective's variance over the scored trials (Optuna's fANOVA,
    on every trial's last report, as the scheduler left it), and a note; empty where it
    cannot be computed (too few trials, or no key varied)."""
    import optuna
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    scored = [r for r in rows if not math.isnan(r.score)]
    if len(scored) < MIN_TRIALS_FOR_IMPORTANCE:
        return {}, (f"not computed: {len(scored)} scored trial(s); a forest over fewer than "
                    f"{MIN_TRIALS_FOR_IMPORTANCE} is noise")
    dists = {}
    for key, d in cfg.space.items():
        if d.type == "choice":
            dists[key] = CategoricalDistribution([json.dumps(v, sort_keys=True) for v in d.values])
        elif d.type == "randint":
            dists[key] = IntDistribution(int(d.lower), int(d.upper) - 1)
        else:
            dists[key] = FloatDistribution(d.lower, d.upper, log=d.type == "loguniform")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize")
    for r in scored:
        params = {k: json.dumps(v, sort_keys=True) if cfg.space[k].type == "choice"
                  else (v[0] if isinstance(v, list) else v) for k, v in r.params.items()}
        study.add_trial(optuna.trial.create_trial(params=params, distributions=dists, value=r.score))
    try:
        values = optuna.importance.get_param_importances(
            study, evaluator=optuna.importance.FanovaImportanceEvaluator(seed=cfg.seed or 0))
    except (ValueError, RuntimeError, ImportError) as err:  # ImportError: fANOVA's scikit-learn is missing
        return {}, f"not computed: {err}"
    return {k: float(v) for k, v in values.items()}, f"fANOVA over {len(scored)} trials' last objective"


def plot_importance(values: dict[str, float], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(values)[::-1]
    fig, ax = plt.subplots(figsize=(6, 0.35 * len(keys) + 1.2), dpi=110)
    ax.barh([k.rsplit(".", 1)[-1] for k in keys], [values[k] for k in keys], color="#4477aa")
    ax.set_xlabel("share of the objective's variance (fANOVA)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()}"


def cost(rows: list[TrialRow], seeds: list[int], steps: int) -> dict:
    return {"trials": len(rows), "full_budget_trials": sum(r.step >= steps for r in rows),
            "training_steps": sum(r.step for r in rows) * len(seeds),
            "full_run_equivalents": round(sum(r.step for r in rows) * len(seeds) / max(steps, 1), 2),
            "trial_seconds": round(sum(r.seconds for r in rows), 1)}


def report_markdown(cfg: TuneConfig, rows: list[TrialRow], seeds: list[int], steps: int, spent: dict,
                    ranked: tuple[dict[str, float], str], session_seconds: float, curve: list[dict]) -> str:
    """The search's report.md; ``ranked``: each key's importance and how it was computed."""
    keys = list(cfg.space)
    imp, imp_note = ranked
    lines = [f"# Search `{cfg.name}`", "",
             f"Written {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC on {_machine()} by `dasp tune`.", "",
             f"- {cfg.scheduler} with {cfg.search} search, {cfg.num_samples} configs, {steps} steps a full trial; "
             f"seeds {seeds} per config, objective `{cfg.objective}` of each seed's `{cfg.seed_score}` ratio to a "
             "constant-depth predictor on validation (1.0 = flat; lower is better).",
             f"- Cost so far: {spent['trials']} trials ({spent['full_budget_trials']} at the full budget), "
             f"{spent['training_steps']} training steps ({spent['full_run_equivalents']} full runs), "
             f"{spent['trial_seconds'] / 3600:.2f} trial-hours; this invocation {session_seconds / 60:.1f} min.", ""]
    status = {s: sum(r.status == s for r in rows) for s in ("completed", "stopped early", "unfinished", "errored")}
    lines += ["Trials: " + ", ".join(f"{n} {s}" for s, n in status.items() if n) + ".", "",
              "| trial | status | step | objective | " + " | ".join(f"seed {s}" for s in seeds) + " | "
              + " | ".join(k.rsplit(".", 1)[-1] for k in keys) + " |",
              "|" + "---|" * (4 + len(seeds) + len(keys))]
    for r in rows:
        lines.append(f"| {r.trial_id} | {r.status} | {r.step} | {r.score:.3f} | "
                     + " | ".join(f"{r.per_seed.get(s, {}).get('score', float('nan')):.3f}" for s in seeds) + " | "
                     + " | ".join(_value(r.params.get(k)) for k in keys) + " |")
    lines += ["", f"Key importance ({imp_note}):", ""]
    lines += [f"- `{k}`: {v:.2f}" for k, v in imp.items()] or ["- none"]
    lines += ["", "![trials](trials.png)", ""] + (["![the best so far against the steps spent](progress.png)", ""]
                                                   if curve else []) + (["![importance](importance.png)", ""] if imp else [])
    return "\n".join(lines) + "\n"


def summarise(cfg, grid, job, steps: int, folder: str, parent_run_id: str | None,
              session_seconds: float = 0.0, tag_runs: bool = True) -> TuneOutcome:
    """The report of ``grid``, the search of ``cfg`` on base ``job`` (resolved); ``tag_runs``: also
    tag and close the trials' MLflow runs (not while the search may still be running:
    ``--report-only``)."""
    base = job.model_dump(mode="json")
    seeds = cfg.trial_seeds(base.get("seed", 0))
    uri = job.tracking.tracking_uri if job.tracking.enabled else None
    rows = trial_rows(cfg, grid, steps, seeds, folder, uri, job.tracking.experiment)
    if uri and tag_runs:
        tag_children(rows, uri, cfg.name)
    table = format_table(rows, list(cfg.space), seeds)
    print(f"\n[tune] {cfg.name}: {len(rows)} trials, best first\n" + table, flush=True)
    outcome = TuneOutcome(folder, None, None, None, parent_run_id, rows)
    spent = cost(rows, seeds, steps)
    curve = progress(rows, job.train.eval_every, len(seeds))
    ranked = importance(rows, cfg)
    imp = ranked[0]
    scored = [r for r in rows if not math.isnan(r.score)]
    files: dict[str, bytes] = {
        "trials.json": json.dumps({"search": cfg.name, "seeds": seeds, "steps": steps, "cost": spent,
                                   "importance": imp, "progress": curve,
                                   "trials": [asdict(r) for r in rows]}, indent=1).encode(),
        "report.md": report_markdown(cfg, rows, seeds, steps, spent, ranked, session_seconds, curve).encode(),
    }
    text = None
    if scored:
        best = scored[0]
        winner = best_job(cfg, base, best.params)
        text = (f"# Best of search {cfg.name!r}: trial {best.trial_id}, {OBJECTIVE} = {best.score:.4f} "
                f"(seeds {seeds}: " + ", ".join(f"{best.per_seed[s]['score']:.3f}" for s in seeds) + ").\n"
                "# Train it: dasp train --config best.yaml\n" + dump_yaml(winner))
        files["best.yaml"] = text.encode()
        outcome.best_yaml, outcome.best_trial, outcome.best_value = f"{folder}/best.yaml", best.trial_id, best.score
        print(f"\n[tune] best trial {best.trial_id} ({OBJECTIVE} {best.score:.4f}); best config "
              f"{outcome.best_yaml}:\n" + text, flush=True)
    else:
        print("[tune] no trial reported a validation score: no best.yaml", file=sys.stderr)
    with tempfile.TemporaryDirectory() as tmp:
        plot_trials(rows, cfg, os.path.join(tmp, "trials.png"))
        if curve:
            plot_progress({f"{cfg.name} ({cfg.scheduler}, {cfg.search})": curve}, steps, os.path.join(tmp, "progress.png"))
        if imp:
            plot_importance(imp, os.path.join(tmp, "importance.png"))
        for name in ("trials.png", "progress.png", "importance.png"):
            if os.path.exists(os.path.join(tmp, name)):
                files[name] = Path(tmp, name).read_bytes()
        for root in [folder] + ([cfg.report_dir] if cfg.report_dir else []):
            for name, data in files.items():
                storage.atomic_write_bytes(storage.join(root, name), data)
        if parent_run_id:
            logger = tracking.RunLogger(job.tracking.tracking_uri, parent_run_id)
            for name, data in files.items():
                Path(tmp, name).write_bytes(data)
                logger.artifact(str(Path(tmp, name)), "plots" if name.endswith(".png") else None)
            logger.text(table + "\n", "trials.txt")
            for key, value in {"num_trials": len(rows), "num_stopped_early": sum(r.status == "stopped early" for r in rows),
                               "training_steps": spent["training_steps"], "trial_seconds": spent["trial_seconds"],
                               **({"best_" + OBJECTIVE: outcome.best_value} if scored else {})}.items():
                logger.client.log_metric(parent_run_id, key, value)
            if scored:
                logger.tag("dasp.best_trial", outcome.best_trial)
                if scored[0].run_id:
                    logger.tag("dasp.best_run_id", scored[0].run_id)
                for k, v in scored[0].params.items():
                    logger.tag(f"best.{k}", json.dumps(v) if isinstance(v, list) else str(v))
    return outcome
