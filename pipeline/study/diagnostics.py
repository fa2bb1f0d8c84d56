"""What the study reports beside its tables: the domain gap and the inside of the adversarial game.

Every number here is read back from the study's MLflow runs (the run ids of its result files):
- **domain gap**: each row's test abs_rel@60 on night and on day (``test/`` and ``test_day/``
  metrics), the constant-depth predictor's on the same frames (``*/const_abs_rel_60``, see
  :mod:`dasp.health`), and their ratio, mean +- std over seeds;
- **the adversarial game**: the histories of ``train/d_real`` and ``train/d_fake`` (D's mean
  LSGAN logit on priors and on the net's depth, Eqs. 22-23), ``train/grad_ratio`` (the size
  of weight_g x L_G's gradient against L_self's at the depth net's output,
  ``dasp.step.gradient_sizes``) and ``train/loss_d``.

``normalisation_stats`` looks at what D is shown: every map divided by its own mean
(``normalize_depth_sequence``), for the priors, the net's night depth and the night GT.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dasp.inference import DepthPredictor
from pipeline.shards import StreamShape, eval_loader, prior_train_loader

GAP_METRIC = "abs_rel_60"
DOMAIN_PREFIXES = {"night": "test", "day": "test_day"}
ADVERSARIAL_METRICS = ("train/d_real", "train/d_fake", "train/grad_ratio", "train/loss_d")
FINAL_SHARE = 0.2  # the "final" adversarial figures average the last 20 % of the logged steps


def mean_std(values: list[float]) -> dict:
    """Mean, sample std (ddof=1; 0 for one value) and count of the finite ``values``."""
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if a.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0, "n": int(a.size),
            "values": [float(v) for v in a]}


def _run_metrics(client, run_id: str) -> dict[str, float]:
    """A run's latest metrics; {} for a run this store does not hold (as a missing history reads)."""
    from mlflow.exceptions import MlflowException

    try:
        return client.get_run(run_id).data.metrics
    except MlflowException as err:
        if err.error_code != "RESOURCE_DOES_NOT_EXIST":
            raise
        return {}


def domain_gap(client, rows: dict[str, dict]) -> list[dict]:
    """Per row and domain: the net's abs_rel@60, the constant predictor's, and their ratio.

    ``rows``: row name -> {"label": str, "run_ids": [...]}. A run without a domain's metrics
    (an older result), or not in this store (a row file restored from another study's store),
    is left out of that domain's figures.
    """
    out = []
    for name, row in rows.items():
        runs = [_run_metrics(client, r) for r in row["run_ids"] if r]
        for domain, prefix in DOMAIN_PREFIXES.items():
            pairs = [(m[f"{prefix}/{GAP_METRIC}"], m[f"{prefix}/const_{GAP_METRIC}"]) for m in runs
                     if f"{prefix}/{GAP_METRIC}" in m and f"{prefix}/const_{GAP_METRIC}" in m]
            if not pairs:
                continue
            out.append({"row": name, "label": row.get("label") or name, "domain": domain,
                        "abs_rel_60": mean_std([a for a, _ in pairs]),
                        "constant": mean_std([c for _, c in pairs]),
                        "ratio": mean_std([a / c for a, c in pairs])})
    return out


def adversarial_curves(client, rows: dict[str, dict], metrics=ADVERSARIAL_METRICS) -> dict:
    """Per row with an adversarial branch: per metric, its history over the steps every seed
    logged, as {"steps", "mean", "min", "max", "final": mean_std of each seed's final share}."""
    out: dict = {}
    for name, row in rows.items():
        curves = {}
        for metric in metrics:
            histories = []
            for run_id in row["run_ids"]:
                if run_id:
                    points = client.get_metric_history(run_id, metric)
                    if points:
                        histories.append({p.step: p.value for p in points})
            if not histories:
                continue
            steps = sorted(set.intersection(*[set(h) for h in histories]))
            if not steps:
                continue
            vals = np.array([[h[s] for s in steps] for h in histories])
            tail = max(1, int(round(FINAL_SHARE * len(steps))))
            curves[metric] = {"steps": steps, "mean": vals.mean(0).tolist(), "min": vals.min(0).tolist(),
                              "max": vals.max(0).tolist(), "final": mean_std(vals[:, -tail:].mean(1).tolist())}
        if curves:
            out[name] = {"label": row.get("label") or name, **curves}
    return out


def format_mean_std(s: dict, digits: int = 3) -> str:
    """``mean ± std`` of a :func:`mean_std` summary (the mean alone for one value; – for none)."""
    if not s or s.get("mean") is None:
        return "–"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f}" if s["n"] > 1 else f"{s['mean']:.{digits}f}"


def domain_gap_markdown(gap: list[dict]) -> str:
    lines = ["## Domain gap (test abs_rel@60, and its ratio to a constant-depth predictor)", "",
             "A ratio of 1.00 is a net that learned nothing; below 1 it learned depth.", "",
             "| Row | night | constant (night) | ratio (night) | day | constant (day) | ratio (day) |",
             "|---|---|---|---|---|---|---|"]
    by_row: dict[str, dict] = {}
    for g in gap:
        by_row.setdefault(g["row"], {"label": g["label"]})[g["domain"]] = g
    for r in by_row.values():
        cells = []
        for domain in ("night", "day"):
            g = r.get(domain)
            cells += [format_mean_std(g["abs_rel_60"]), format_mean_std(g["constant"]), format_mean_std(g["ratio"], 2)] if g else ["–"] * 3
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines + [""])


def adversarial_markdown(curves: dict) -> str:
    lines = ["## Inside the adversarial game (mean of the last 20 % of logged steps, over seeds)", "",
             "d_real / d_fake: D's mean LSGAN logit on the priors / on the net's night depth (1 = real, 0 = fake). "
             "grad ratio: ||grad of weight_g L_G|| / ||grad of L_self|| at the target's disparity.", "",
             "| Row | d_real | d_fake | d_real - d_fake | grad ratio | L_D |", "|---|---|---|---|---|---|"]
    for c in curves.values():
        real, fake = c.get("train/d_real", {}).get("final"), c.get("train/d_fake", {}).get("final")
        gap = None
        if real and fake and real.get("values") and fake.get("values"):
            gap = mean_std([a - b for a, b in zip(real["values"], fake["values"], strict=False)])
        lines.append(f"| {c['label']} | {format_mean_std(real)} | {format_mean_std(fake)} | {format_mean_std(gap)} | "
                     f"{format_mean_std(c.get('train/grad_ratio', {}).get('final'), 4)} | "
                     f"{format_mean_std(c.get('train/loss_d', {}).get('final'))} |")
    return "\n".join(lines + [""])


def save_figure(fig, path: Path) -> bool:
    """Lay out, write and close a matplotlib figure (the folder is made); True."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")  # keeps a legend placed outside the axes
    plt.close(fig)
    return True


def plot_domain_gap(gap: list[dict], path: Path, title: str = "") -> bool:
    """Bars: each row's night and day ratio to the constant predictor (error bar: seeds' min-max)."""
    if not gap:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(g["label"] for g in gap))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(labels) + 2), 4.0), dpi=120)
    width = 0.38
    for k, (domain, colour) in enumerate((("day", "#e0a030"), ("night", "#3050a0"))):
        xs, ys, lo, hi = [], [], [], []
        for i, label in enumerate(labels):
            g = next((g for g in gap if g["label"] == label and g["domain"] == domain), None)
            if g is None or g["ratio"]["mean"] is None:
                continue
            v = g["ratio"]["values"]
            xs.append(i + (k - 0.5) * width)
            ys.append(g["ratio"]["mean"])
            lo.append(g["ratio"]["mean"] - min(v))
            hi.append(max(v) - g["ratio"]["mean"])
        ax.bar(xs, ys, width, yerr=[lo, hi], color=colour, label=f"{domain} test", capsize=3)
    ax.axhline(1.0, color="gray", ls="--", lw=1, label="constant-depth predictor")
    ax.set_xticks(range(len(labels)), labels, rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("abs_rel@60 / constant's (lower is better)")
    ax.set_title(title or "domain gap", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path)


def plot_adversarial(curves: dict, path: Path, title: str = "") -> bool:
    """Three panels over training: d_real (solid) and d_fake (dashed); the gradient ratio; L_D."""
    if not curves:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=120)
    for c in curves.values():
        colour = None
        for metric, ax, style in (("train/d_real", axes[0], "-"), ("train/d_fake", axes[0], "--"),
                                  ("train/grad_ratio", axes[1], "-"), ("train/loss_d", axes[2], "-")):
            if metric not in c:
                continue
            m = c[metric]
            label = c["label"] if metric in ("train/d_real", "train/grad_ratio", "train/loss_d") else None
            line, = ax.plot(m["steps"], m["mean"], style, color=colour, lw=1.2, label=label)
            colour = line.get_color()
    axes[0].set_title("D's mean logit: priors (solid), night depth (dashed)", fontsize=9)
    axes[1].set_title("||grad weight_g L_G|| / ||grad L_self|| at the disparity", fontsize=9)
    axes[1].set_yscale("log")
    axes[2].set_title("L_D (Eq. 22)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("training step")
        ax.grid(alpha=0.3)
    # One legend under the three panels: inside one it hides the curves once there are many rows.
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=7, frameon=False)
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(fig, path)


def normalised_values(depth: np.ndarray) -> np.ndarray:
    """Every map of ``depth`` (... x H x W) divided by its own mean, as D sees it, flattened."""
    depth = np.asarray(depth, dtype=np.float64)
    return (depth / np.maximum(depth.mean(axis=(-2, -1), keepdims=True), 1e-6)).ravel()


def normalisation_stats(samples: dict[str, np.ndarray]) -> dict:
    """Per source (priors, the net's depth, GT): quantiles of the mean-normalised depth and the
    share of pixels beyond 3x the map's mean (far structure that the normalisation keeps)."""
    out = {}
    for name, values in samples.items():
        v = values[np.isfinite(values) & (values > 0)]
        if v.size == 0:
            continue
        q = np.quantile(v, [0.05, 0.5, 0.95])
        out[name] = {"p05": float(q[0]), "median": float(q[1]), "p95": float(q[2]), "std": float(v.std()),
                     "beyond_3x_mean": float((v > 3).mean()), "pixels": int(v.size)}
    return out


def normalisation_markdown(stats: dict) -> str:
    lines = ["## What the discriminator sees: depth divided by each map's mean", "",
             "| Maps | 5 % | median | 95 % | std | share > 3x mean |", "|---|---|---|---|---|---|"]
    lines += [f"| {k} | {s['p05']:.2f} | {s['median']:.2f} | {s['p95']:.2f} | {s['std']:.2f} | "
              f"{100 * s['beyond_3x_mean']:.1f} % |" for k, s in stats.items()]
    return "\n".join(lines + [""])


def plot_normalisation(samples: dict[str, np.ndarray], path: Path, title: str = "") -> bool:
    """Histograms (log x) of the mean-normalised depth of each source."""
    if not samples:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    bins = np.logspace(-2, 1.5, 60)
    for name, values in samples.items():
        v = values[np.isfinite(values) & (values > 0)]
        if v.size:
            ax.hist(np.clip(v, bins[0], bins[-1]), bins=bins, density=True, histtype="step", lw=1.5, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("depth / the map's mean (what D is shown)")
    ax.set_ylabel("density")
    ax.set_title(title or "per-map normalisation", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def collect_normalisation_samples(prior_url: str, windows_url: str, split: str, checkpoints: dict[str, str],
                                  max_maps: int = 32, seed: int = 0) -> dict[str, np.ndarray]:
    """Mean-normalised depth of ``max_maps`` maps from each source: the priors (the teacher on
    day windows), the night GT of ``split``, and each checkpoint's depth on those night frames."""
    samples: dict[str, np.ndarray] = {}
    loader = prior_train_loader(prior_url, StreamShape(max_maps, 1, seed, num_workers=0), num_frames=1)
    samples["priors (teacher on day)"] = normalised_values(next(iter(loader))[:, :, 0].numpy())
    frames, gts = [], []
    for batch in eval_loader(windows_url, split=split, batch_size=8, domain="night"):
        f = batch["frames"]
        frames.append(f[:, f.shape[1] // 2] if f.dim() == 5 else f)
        gts.append(batch["depth"][:, 0].float().numpy())
        if sum(len(x) for x in frames) >= max_maps:
            break
    images = torch.cat(frames)[:max_maps]
    gt = np.concatenate(gts)[:max_maps]
    valid = gt > 0  # GT is sparse where it is missing; normalise over the valid pixels only
    gt_norm = gt / np.maximum((gt * valid).sum(axis=(-2, -1), keepdims=True)
                              / np.maximum(valid.sum(axis=(-2, -1), keepdims=True), 1), 1e-6)
    samples["night GT"] = gt_norm[valid]
    for name, path in checkpoints.items():
        with torch.no_grad():
            depth = DepthPredictor.load(path, device="cpu")(images)[0][:, 0].numpy()
        samples[name] = normalised_values(depth)
    return samples
