"""What a trial reports to Tune: each seed's score and their aggregate, the ``objective``.

A seed's score is a ratio to the constant-depth predictor on the same validation frames
(abs_rel@60 / the constant's), so 1.0 is a flat prediction. A seed whose validation is not
finite scores ``flat_penalty`` (1.0: the constant's), so that a collapsed seed counts against
its config; Ray's ``Repeater`` would drop its NaN from the mean instead.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.config import VAL_METRIC

OBJECTIVE = "objective"  # what Tune minimises (mode min)
CONST_METRIC = "val_const_abs_rel_60"  # the constant-depth predictor's abs_rel@60 on the same frames
BEST_METRIC = "best_" + VAL_METRIC  # min over a run's evaluations so far


def _ratio(value, const, penalty: float) -> float:
    ok = all(isinstance(v, (int, float)) and math.isfinite(v) for v in (value, const)) and const > 0
    return float(value) / float(const) if ok else penalty


def seed_score(metrics: dict, how: str, penalty: float) -> float:
    """One seed's score at an evaluation (``seed_score``: best | last | best_and_last)."""
    const = metrics.get(CONST_METRIC)
    best = _ratio(metrics.get(BEST_METRIC), const, penalty)
    last = _ratio(metrics.get(VAL_METRIC), const, penalty)
    return {"best": best, "last": last, "best_and_last": 0.5 * (best + last)}[how]


def aggregate(scores: list[float], how: str, std_weight: float = 1.0) -> float:
    """The seeds' scores as one value (``objective``: mean | worst | mean_plus_std, the
    population std, which is half the gap for two seeds)."""
    values = np.asarray(scores, dtype=float)
    if how == "worst":
        return float(values.max())
    if how == "mean_plus_std":
        return float(values.mean() + std_weight * values.std())
    return float(values.mean())


def trial_metrics(cfg, seeds: list[int], per_seed: list[dict]) -> dict:
    """The report of one evaluation round: the objective, each seed's score, ratios and step
    (``seed<N>/...``), and the seeds' means of the validation metrics (one seed: its own)."""
    scores = [seed_score(m, cfg.seed_score, cfg.flat_penalty) for m in per_seed]
    out = {OBJECTIVE: aggregate(scores, cfg.objective, cfg.objective_std_weight),
           "step": min(int(m.get("step", 0)) for m in per_seed)}
    for seed, metrics, score in zip(seeds, per_seed, scores, strict=True):
        const = metrics.get(CONST_METRIC)
        out[f"seed{seed}/score"] = score
        out[f"seed{seed}/best_ratio"] = _ratio(metrics.get(BEST_METRIC), const, cfg.flat_penalty)
        out[f"seed{seed}/last_ratio"] = _ratio(metrics.get(VAL_METRIC), const, cfg.flat_penalty)
        for key in ("val_spread", "val_log_corr"):  # the game's health: a flat seed shows here first
            if key in metrics:
                out[f"seed{seed}/{key}"] = metrics[key]
    for key in (VAL_METRIC, BEST_METRIC, CONST_METRIC):
        values = [m[key] for m in per_seed if isinstance(m.get(key), (int, float)) and math.isfinite(m[key])]
        if values:
            out[key] = float(np.mean(values))
    return out
