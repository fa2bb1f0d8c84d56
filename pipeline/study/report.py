"""The study's report (stage 3 of ``pipeline.study.run``): Tables I-III, the validation curves,
the picture grid, the sanity references and the diagnostics (``pipeline.study.diagnostics``), written
to ``tables.md`` / ``tables.json`` and PNGs in the study's output folder.

Every function takes the :class:`pipeline.study.config.Study` it reports on; nothing here trains.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from dasp.inference import DepthPredictor
from pipeline import storage, tracking
from pipeline.evaluate import evaluate_predictions
from pipeline.shards import eval_loader
from pipeline.study import diagnostics as diag
from pipeline.study import verdicts
from pipeline.study.config import Study
from pipeline.study.diagnostics import format_mean_std, mean_std
from pipeline.viz import colorize_depth, contact_sheet, save_png

METRICS = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
METRIC_HEAD = {"abs_rel": "Abs Rel", "sq_rel": "Sq Rel", "rmse": "RMSE", "rmse_log": "RMSE log",
               "a1": "δ<1.25", "a2": "δ<1.25²", "a3": "δ<1.25³"}
TABLE2_METRICS = ["abs_rel", "sq_rel", "rmse", "a1", "a2", "a3"]  # the paper's Table II columns
VAL_CURVE_METRIC = "val/abs_rel_60"


def collect(study: Study) -> dict[str, list[dict]]:
    out = {}
    for row in study.cfg.rows:
        results = [r for s in study.seeds_for(row) if (r := study.load_result(row, s)) is not None]
        out[row.name] = results
    return out


def summarise(study: Study, results: dict[str, list[dict]]) -> dict:
    """Per row: mean/std over seeds of every test metric at every cap, plus val abs_rel@60."""
    rows = {}
    for row in study.cfg.rows:
        res = results.get(row.name) or []
        if row.kind == "teacher":
            stage, proj, stlm, aslm, frames, disc = "teacher", False, False, False, None, None
        else:
            job = study.job(row, study.cfg.seeds[0])
            adv = job.stage == "dasp"
            stage = job.stage
            proj = job.method.loss.use_proj
            disc = job.method.discriminator.kind if adv else None
            stlm = disc == "splb" and job.method.discriminator.use_stlm
            aslm = disc == "splb" and job.method.discriminator.use_aslm
            frames = job.method.discriminator.num_frames if adv else None
        caps = sorted({cap for r in res for cap in r["test"]}, key=float)
        rows[row.name] = {
            "label": row.label or row.name, "kind": row.kind, "stage": stage, "proj": proj, "discriminator": disc,
            "stlm": stlm, "aslm": aslm, "num_frames": frames, "seeds": [r["seed"] for r in res],
            "test": {cap: {m: mean_std([r["test"][cap].get(m) for r in res]) for m in METRICS} for cap in caps},
            "val_abs_rel_60": mean_std([r.get("val", {}).get("60", {}).get("abs_rel") for r in res]),
            "steps": res[0]["steps"] if res else None,
            "run_ids": [r.get("run_id") for r in res],
            "seconds_per_run": mean_std([r.get("seconds") for r in res]),
        }
    return rows


def tables(study: Study, summary: dict) -> dict:
    t1, t2, t3 = [], [], []
    for row in study.cfg.rows:
        s = summary[row.name]
        if row.table1:
            for cap in ("40", "60"):
                if cap in s["test"]:
                    t1.append({"method": row.table1, "row": row.name, "max_depth": f"{cap}m",
                               **{m: s["test"][cap][m] for m in METRICS}})
        if row.table2 and "60" in s["test"]:
            t2.append({"frames": s["num_frames"], "row": row.name, **{m: s["test"]["60"][m] for m in TABLE2_METRICS}})
        if row.table3 is not None and "60" in s["test"]:
            t3.append({"#": row.table3, "row": row.name, "proj": s["proj"], "stlm": s["stlm"], "aslm": s["aslm"],
                       "discriminator": s["discriminator"],
                       **{m: s["test"]["60"][m] for m in METRICS}})
    t1.sort(key=lambda r: r["max_depth"])  # all 40 m rows, then all 60 m rows, as the paper
    t2.sort(key=lambda r: (r["frames"] is None, r["frames"] or 0))
    t3.sort(key=lambda r: r["#"])
    return {"table1": t1, "table2": t2, "table3": t3}


def per_seed(study: Study, results: dict[str, list[dict]]) -> dict:
    """Each row's night test abs_rel@60 per seed as a ratio to a constant-depth predictor on the
    same frames (1 = learned nothing), and against the baseline row of the same seed: the ratio
    of the two and their paired difference (rows share a seed, so seed noise cancels)."""
    const = next((r["test_health"]["const_abs_rel_60"] for rs in results.values() for r in rs
                  if (r.get("test_health") or {}).get("const_abs_rel_60")), None)
    if not const:
        return {}
    def over_const(key: str) -> dict[str, dict[int, float]]:  # key: a row file's test metrics ("test", "test_final")
        return {name: {r["seed"]: r[key]["60"]["abs_rel"] / const for r in rs
                       if (r.get(key) or {}).get("60", {}).get("abs_rel") is not None} for name, rs in results.items()}

    ratios, finals = over_const("test"), over_const("test_final")
    base = study.baseline_row()
    base_ratios = ratios.get(base, {}) if base else {}
    rows = {}
    for name, by_seed in ratios.items():
        paired = sorted(set(by_seed) & set(base_ratios)) if name != base else []
        rows[name] = {"ratio": {str(s): v for s, v in by_seed.items()}, **mean_std(list(by_seed.values())),
                      "over_baseline": {str(s): by_seed[s] / base_ratios[s] for s in paired},
                      "minus_baseline": {str(s): by_seed[s] - base_ratios[s] for s in paired},
                      # the final checkpoint beside the reported (best on validation) one
                      "final_ratio": {str(s): v for s, v in finals[name].items()},
                      "final_over_best": {str(s): v / by_seed[s] for s, v in finals[name].items() if s in by_seed}}
    return {"constant_abs_rel_60": const, "baseline": base, "rows": rows}


def per_seed_markdown(study: Study, seeds: dict, summary: dict) -> list[str]:
    if not seeds:
        return []
    cols = [str(s) for s in study.all_seeds()]

    def by_seed(values: dict, spec: str) -> list[str]:  # one cell per seed, – where it did not run
        return [format(values[s], spec) if s in values else "–" for s in cols]

    lines = []
    for name, r in seeds["rows"].items():
        paired = r["over_baseline"]  # empty for the baseline itself
        lines.append([summary[name]["label"], *by_seed(r["ratio"], ".3f"), format_mean_std(r),
                      ", ".join(by_seed(paired, ".2f")) if paired else "",
                      ", ".join(by_seed(r["minus_baseline"], "+.3f")) if paired else ""])
    base = summary[seeds["baseline"]]["label"] if seeds.get("baseline") in summary else "the baseline"
    out = [f"## Per seed (night test, abs_rel@60 over a constant's {seeds['constant_abs_rel_60']:.4f})", "",
           f"Against {base} of the same seed: the ratio of the two, and the paired difference.", ""] + markdown_table(
        ["Row", *(f"seed {s}" for s in cols), "mean ± std", "/ baseline, per seed", "− baseline, per seed"], lines)
    finals = [[summary[name]["label"], *by_seed(r["final_ratio"], ".3f"), format_mean_std(mean_std(
        list(r["final_ratio"].values()))), ", ".join(by_seed(r["final_over_best"], ".2f")),
        f"{max(r['final_over_best'].values()):.2f}"] for name, r in seeds["rows"].items() if r.get("final_over_best")]
    if finals:
        out += ["## Final against best checkpoint (night test, ratio to a constant)", "",
                "Each run's final checkpoint, beside the one reported (its best on validation): the final "
                "checkpoint's ratio, and final / best per seed (1.00: the rule saved nothing; above: the run "
                "drifted after its best).", ""] + markdown_table(
            ["Row", *(f"seed {s}" for s in cols), "mean ± std", "final / best, per seed", "worst final / best"],
            finals)
    return out


def compute(study: Study, results: dict[str, list[dict]]) -> dict:
    """What the study cost: per row and in all, the runs' wall seconds (training, validation and
    the test evaluation) and, for a local runner, core-hours at ``runner.torch_threads`` cores a
    run (in-process runs hold that many; a cluster's are its own business)."""
    cores = study.cfg.runner.torch_threads if study.cfg.runner.kind == "local" else None
    rows = {}
    for name, rs in results.items():
        seconds = [r["seconds"] for r in rs if r.get("seconds") is not None]
        rows[name] = {"runs": len(seconds), "seconds": float(sum(seconds)),
                      "core_hours": float(sum(seconds)) * cores / 3600 if cores else None}
    total = sum(r["seconds"] for r in rows.values())
    return {"cores_per_run": cores, "rows": rows, "seconds": total,
            "core_hours": total * cores / 3600 if cores else None}


def compute_markdown(study: Study, cost: dict, summary: dict) -> list[str]:
    if not cost["rows"]:
        return []
    hours = lambda x: "–" if x is None else f"{x:.2f}"  # noqa: E731
    lines = [[summary[name]["label"], r["runs"], f"{r['seconds'] / 60:.1f}", hours(r["core_hours"])]
             for name, r in cost["rows"].items() if r["runs"]]
    lines.append(["all rows", sum(r["runs"] for r in cost["rows"].values()), f"{cost['seconds'] / 60:.1f}",
                  hours(cost["core_hours"])])
    per_run = f"{cost['cores_per_run']} core(s) a run" if cost["cores_per_run"] else "a cluster's runs"
    return ["## Compute", "", f"Wall time of the finished runs (training, validation, test evaluation), {per_run}; "
            "runs side by side (runner.parallel) overlap in wall time, not in core-hours.", ""] + markdown_table(
        ["Row", "runs", "minutes", "core-hours"], lines)


def markdown_table(header: list, rows: list[list]) -> list[str]:
    """The lines of a Markdown table, and a blank line after it."""
    return ["| " + " | ".join(map(str, header)) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(map(str, row)) + " |" for row in rows), ""]


def tables_markdown(study: Study, tabs: dict, summary: dict, seeds: dict | None = None) -> str:
    c = study.cfg
    n_seeds = len(c.seeds)
    out = [f"# Study `{c.name}`", ""]
    if c.description:
        out += [c.description.strip(), ""]
    (height, width), steps = study.size(), study.steps()
    out += [f"Budget {steps} steps per row at {height}x{width}; seeds {c.seeds}; "
            f"mean ± std (sample std, ddof=1) over seeds; metrics on the night **test** split "
            f"of each run's best checkpoint on validation (nothing selected on test).", ""]
    tick = lambda b: "✓" if b else "×"  # noqa: E731
    if tabs["table1"]:
        out += ["## Table I: comparison (night test)", ""] + markdown_table(
            ["Method", "Max Depth", *(METRIC_HEAD[m] for m in METRICS)],
            [[r["method"], r["max_depth"], *(format_mean_std(r[m]) for m in METRICS)] for r in tabs["table1"]])
    if tabs["table2"]:
        out += ["## Table II: number of prior frames T (60 m)", ""] + markdown_table(
            ["Number of Frames", *(METRIC_HEAD[m] for m in TABLE2_METRICS)],
            [[f"Frame({r['frames']})", *(format_mean_std(r[m]) for m in TABLE2_METRICS)] for r in tabs["table2"]])
    if tabs["table3"]:
        out += ["## Table III: ablation (60 m)", ""] + markdown_table(
            ["#", "Proj", "STLM", "ASLM", "D", *(METRIC_HEAD[m] for m in METRICS)],
            [[r["#"], tick(r["proj"]), tick(r["stlm"]), tick(r["aslm"]), r["discriminator"] or "–",
              *(format_mean_std(r[m]) for m in METRICS)] for r in tabs["table3"]])
    rows = []
    for s in summary.values():
        test = s["test"].get("60", {}).get("abs_rel", {"mean": None, "n": 0})
        sec = s["seconds_per_run"]
        rows.append([s["label"], s["stage"], s["discriminator"] or "–", tick(s["proj"]), tick(s["stlm"]),
                     tick(s["aslm"]), s["num_frames"] or "–",
                     f"{len(s['seeds'])}/{1 if s['kind'] == 'teacher' else n_seeds}",
                     format_mean_std(test), format_mean_std(s["val_abs_rel_60"]),
                     "–" if sec["mean"] is None else format(sec["mean"], ".0f")])
    out += ["## Every row (abs_rel @ 60 m)", ""] + markdown_table(
        ["Row", "Stage", "D", "Proj", "STLM", "ASLM", "T", "seeds", "test abs_rel@60", "val abs_rel@60", "s/run"], rows)
    out += per_seed_markdown(study, seeds or {}, summary)
    return "\n".join(out)


def plot_val_curves(study: Study, summary: dict, path: Path) -> bool:
    """Validation abs_rel@60 vs step per row (mean over seeds, band = min..max), from MLflow."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    client = tracking.client(study.tracking_uri)
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    drawn = False
    for s in summary.values():
        histories = []
        for run_id in s["run_ids"]:
            if not run_id:
                continue
            try:
                h = client.get_metric_history(run_id, VAL_CURVE_METRIC)
            except Exception:  # noqa: BLE001 - a missing run only loses its curve
                continue
            if h:
                histories.append({p.step: p.value for p in h})
        if not histories:
            continue
        if s["kind"] == "teacher":
            ax.axhline(np.mean([list(h.values())[-1] for h in histories]), ls="--", color="gray",
                       label=f"{s['label']} (no night training)")
            drawn = True
            continue
        steps = sorted(set.intersection(*[set(h) for h in histories]))
        if not steps:
            continue
        vals = np.array([[h[st] for st in steps] for h in histories])
        line, = ax.plot(steps, vals.mean(0), marker="o", ms=3, label=f"{s['label']} (n={len(histories)})")
        if len(histories) > 1:
            ax.fill_between(steps, vals.min(0), vals.max(0), color=line.get_color(), alpha=0.15)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xlabel("training step")
    ax.set_ylabel("validation abs_rel @ 60 m (night)")
    height, width = study.size()
    ax.set_title(f"study {study.cfg.name}: {height}x{width}, mean over seeds (band: min-max)",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return diag.save_figure(fig, path)


def picture_grid(study: Study, results: dict[str, list[dict]], path: Path) -> bool:
    """The same night test frames (columns) for every row (rows): image, GT, then each row's
    prediction, median-scaled to the GT as in the evaluation."""
    g = study.cfg.grid
    ev = study.eval_job()
    cap = max(ev.eval.caps)
    frames, gts = [], []
    for i, batch in enumerate(eval_loader(study.windows_url, split=ev.data.test_split, batch_size=1, domain="night")):
        if i % g.stride:
            continue
        f = batch["frames"]
        frames.append(f[:, f.shape[1] // 2] if f.dim() == 5 else f)
        gts.append(batch["depth"][0, 0].float().numpy())
        if len(frames) >= g.num_frames:
            break
    if not frames:
        return False
    seed = g.seed if g.seed is not None else study.cfg.seeds[0]
    images = torch.cat(frames)
    rgb = [(im.permute(1, 2, 0).clamp(0, 1).numpy() * 255).astype(np.uint8) for im in images]
    h, w = rgb[0].shape[:2]

    def fit(img):
        if img.shape[:2] == (h, w):
            return img
        t = torch.from_numpy(img).permute(2, 0, 1)[None].float()
        return F.interpolate(t, (h, w), mode="nearest")[0].permute(1, 2, 0).byte().numpy()

    rows = [rgb, [fit(colorize_depth(gt, max_depth=cap)) for gt in gts]]
    labels = ["night image", "ground truth"]
    torch.set_num_threads(study.cfg.runner.torch_threads)
    for row in study.cfg.rows:
        res = [r for r in results.get(row.name, []) if r.get("checkpoint") and Path(r["checkpoint"]).exists()]
        res = [r for r in res if r["seed"] == seed] or res
        if not res:
            continue
        predictor = DepthPredictor.load(res[0]["checkpoint"], device="cpu")
        with torch.no_grad():
            pred = predictor(images)[0][:, 0].numpy()
        cells = []
        for p, gt in zip(pred, gts, strict=True):
            p = F.interpolate(torch.from_numpy(p)[None, None], gt.shape, mode="nearest")[0, 0].numpy()
            valid = (gt > ev.eval.min_depth) & (gt < cap)
            scale = np.median(gt[valid]) / max(np.median(p[valid]), 1e-6) if valid.any() else 1.0
            cells.append(fit(colorize_depth(np.clip(p * scale, ev.eval.min_depth, cap), max_depth=cap)))
        rows.append(cells)
        labels.append(f"{row.label or row.name} (seed {res[0]['seed']})")
    sheet = contact_sheet(rows, labels=labels)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_png(str(path), sheet)
    return True


def sanity_checks(study: Study, results: dict[str, list[dict]]) -> dict:
    """References that tell a learned model from a degenerate one.

    - ``constant_depth``: the test metrics of a constant-depth predictor (after the per-image
      median scaling of the protocol, any spatially flat map scores exactly this). A row that
      matches it has learned no structure.
    - ``depth_cv``: per checkpoint, the mean over a few test frames of std/mean of the predicted
      depth; ~0 means a flat (collapsed) map, e.g. a sigmoid disparity saturated at min_depth.
      A collapsed *teacher* makes constant priors, which the discriminator then calls "real".
    """
    ev = study.eval_job()
    torch.set_num_threads(study.cfg.runner.torch_threads)
    def constant(domain: str):
        loader = eval_loader(study.windows_url, split=ev.data.test_split, batch_size=8, domain=domain)
        return evaluate_predictions(lambda x: torch.ones(x.shape[0], 1, *x.shape[-2:]), loader, ev.eval)

    const = constant("night")
    frames = []
    for batch in eval_loader(study.windows_url, split=ev.data.test_split, batch_size=4, domain="night"):
        f = batch["frames"]
        frames.append(f[:, f.shape[1] // 2] if f.dim() == 5 else f)
        break
    images = torch.cat(frames)
    cv = {}
    paths = [("teacher", study.teacher_ckpt)] + [
        (f"{name}/s{r['seed']}", r["checkpoint"]) for name, rs in results.items() for r in rs
        if r.get("kind") == "train" and r.get("checkpoint")]
    for key, ckpt in paths:
        if not ckpt or not Path(ckpt).exists():
            continue
        with torch.no_grad():
            depth = DepthPredictor.load(ckpt, device="cpu")(images)[0].flatten(1)
        cv[key] = float((depth.std(1) / depth.mean(1).clamp_min(1e-9)).mean())
    try:
        const_day = {f"{c:g}": m for c, m in constant("day").metrics.items()}
    except Exception:  # noqa: BLE001 - a dataset without day test windows has no day reference
        const_day = None
    return {"constant_depth": {f"{c:g}": m for c, m in const.metrics.items()}, "constant_depth_day": const_day,
            "depth_cv": cv}


def _sanity_markdown(checks: dict) -> str:
    c60 = checks["constant_depth"].get("60", {})
    lines = ["## Sanity references", "",
             f"- A constant-depth predictor scores test abs_rel@60 **{c60.get('abs_rel', float('nan')):.4f}** "
             f"(a1 {c60.get('a1', float('nan')):.3f}) on night"
             + (f" and **{checks['constant_depth_day']['60']['abs_rel']:.4f}** on day"
                if checks.get("constant_depth_day") else "")
             + ": a row at this value has learned no structure.",
             "- Spread of the predicted depth (mean std/mean over 4 test frames; ~0 = flat, collapsed map):", ""]
    lines += [f"  - {k}: {v:.4f}" + ("  **(collapsed)**" if v < 0.01 else "") for k, v in checks["depth_cv"].items()]
    return "\n".join(lines + [""])


def diagnostics(study: Study, summary: dict, results: dict[str, list[dict]], files: dict) -> tuple[dict, str]:
    """The domain gap, the adversarial game and the normalisation, from the MLflow runs and
    the checkpoints; their figures go next to the tables (``files`` gets their paths)."""
    client = tracking.client(study.tracking_uri)
    rows = {name: {"label": s["label"], "run_ids": s["run_ids"]} for name, s in summary.items()}
    out: dict = {"domain_gap": diag.domain_gap(client, rows)}
    adversarial_rows = {n: r for n, r in rows.items() if summary[n]["stage"] == "dasp"}
    out["adversarial"] = diag.adversarial_curves(client, adversarial_rows)
    md = diag.domain_gap_markdown(out["domain_gap"]) + "\n" + diag.adversarial_markdown(out["adversarial"])
    (height, width), steps = study.size(), study.steps()
    title = f"study {study.cfg.name}: {height}x{width}, {steps} steps, seeds {study.cfg.seeds}"
    if diag.plot_domain_gap(out["domain_gap"], study.out / "domain_gap.png", title):
        files["domain_gap"] = str(study.out / "domain_gap.png")
    if diag.plot_adversarial(out["adversarial"], study.out / "adversarial.png", title):
        files["adversarial"] = str(study.out / "adversarial.png")
    seed = study.cfg.grid.seed if study.cfg.grid.seed is not None else study.cfg.seeds[0]
    checkpoints = {"day teacher on night": study.teacher_ckpt} if Path(study.teacher_ckpt).exists() else {}
    for name in sorted(adversarial_rows, key=lambda n: study.row(n).table3 != 8):  # #8 first
        res = [r for r in results.get(name, []) if r["seed"] == seed and Path(r.get("checkpoint") or "").exists()]
        if res:
            checkpoints[f"{summary[name]['label']} on night"] = res[0]["checkpoint"]
            break  # one DASP row: the one the figure explains
    if Path(study.prior_url, "manifest.json").exists():
        samples = diag.collect_normalisation_samples(study.prior_url, study.windows_url,
                                                     study.eval_job().data.test_split, checkpoints)
        out["normalisation"] = diag.normalisation_stats(samples)
        md += "\n" + diag.normalisation_markdown(out["normalisation"])
        if diag.plot_normalisation(samples, study.out / "normalisation.png", title):
            files["normalisation"] = str(study.out / "normalisation.png")
    return out, md


def write_report(study: Study) -> dict:
    results = collect(study)
    summary = summarise(study, results)
    tabs = tables(study, summary)
    seeds = per_seed(study, results)
    md = tables_markdown(study, tabs, summary, seeds)
    judged = verdicts.verdict_table(
        study.cfg.claims, {name: r["ratio"] for name, r in seeds.get("rows", {}).items()},
        {name: {str(r["seed"]): r.get("test_health") for r in rs} for name, rs in results.items()})
    md += "\n".join(verdicts.verdicts_markdown(judged, {name: s["label"] for name, s in summary.items()}))
    cost = compute(study, results)
    md += "\n" + "\n".join(compute_markdown(study, cost, summary))
    files = {"tables_md": str(study.out / "tables.md"), "tables_json": str(study.out / "tables.json")}
    diagnosed: dict = {}
    try:
        diagnosed, diag_md = diagnostics(study, summary, results, files)
        md += "\n" + diag_md
    except Exception as err:  # noqa: BLE001 - the tables matter more than the figures
        print(f"[study] diagnostics failed: {err!r}", file=sys.stderr)
    checks = None
    try:
        checks = sanity_checks(study, results)
        md += "\n" + _sanity_markdown(checks)
    except Exception as err:  # noqa: BLE001 - references are a help, not the result
        print(f"[study] sanity checks failed: {err!r}", file=sys.stderr)
    (height, width), steps = study.size(), study.steps()
    payload = {"study": study.cfg.name, "height": height, "width": width,
               "steps": steps, "seeds": study.cfg.seeds, "experiment": study.experiment,
               "tracking_uri": study.tracking_uri, **tabs, "rows": summary, "per_seed": seeds, "verdicts": judged, "compute": cost,
               **diagnosed, "sanity": checks,
               "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    storage.atomic_write_bytes(str(study.out / "tables.json"), json.dumps(payload, indent=2).encode())
    storage.atomic_write_bytes(str(study.out / "tables.md"), md.encode())
    try:
        if plot_val_curves(study, summary, study.out / "val_curve.png"):
            files["val_curve"] = str(study.out / "val_curve.png")
    except Exception as err:  # noqa: BLE001 - the tables matter more than the plot
        print(f"[study] plot failed: {err!r}", file=sys.stderr)
    try:
        if picture_grid(study, results, study.out / "grid.png"):
            files["grid"] = str(study.out / "grid.png")
    except Exception as err:  # noqa: BLE001
        print(f"[study] picture grid failed: {err!r}", file=sys.stderr)
    print("\n" + md, flush=True)
    print("[study] wrote " + ", ".join(files.values()), flush=True)
    payload["files"] = files
    return payload
