"""The verdict table: each claim of the paper as a pair of study rows, ``better`` against
``worse``, judged on the seeds both ran.

Per seed, the night test abs_rel@60 as a ratio to a constant predictor on the same frames
(:func:`pipeline.study.report.per_seed`); the paired difference better - worse per seed
(negative: the claim holds on that seed); their mean with a 90 % interval and the count of
seeds where it holds. The verdict: *reproduced* when the whole interval is below 0,
*reversed* when it is above, *not separable at this budget* otherwise.

The interval is Student's t over the seeds' paired differences. A percentile bootstrap (kept
in the JSON as ``bootstrap_interval``) has only 10 distinct means over 3 seeds and undercovers:
on the 2026-12-22 rows it called "Proj helps with SPLB" reproduced (90 % interval
[-0.230, -0.000]) with one of the three seeds reversed by +0.054; the t interval is
[-0.406, +0.175].
"""

from __future__ import annotations

import numpy as np

from pipeline.study.config import ClaimConfig

# Student's t, 95th percentile (one side of a 90 % interval), by degrees of freedom; a df
# between two entries takes the smaller one's (the wider interval).
T_95 = {1: 6.314, 2: 2.920, 3: 2.353, 4: 2.132, 5: 2.015, 6: 1.943, 7: 1.895, 8: 1.860, 9: 1.833, 10: 1.812,
        15: 1.753, 20: 1.725, 30: 1.697, 60: 1.671, 120: 1.658}
BOOTSTRAP_SAMPLES = 10_000
INTERVAL = (5.0, 95.0)  # percentiles: the 90 % interval
VERDICTS = ("reproduced", "reversed", "not separable at this budget")


def bootstrap_interval(diffs: list[float], samples: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> tuple[float, float]:
    """The 90 % percentile interval of the mean of ``diffs``, resampled with replacement."""
    values = np.asarray(diffs, dtype=float)
    draws = np.random.default_rng(seed).integers(0, len(values), size=(samples, len(values)))
    means = values[draws].mean(axis=1)
    low, high = np.percentile(means, INTERVAL)
    return float(low), float(high)


def t_interval(diffs: list[float]) -> tuple[float, float]:
    """The 90 % Student-t interval of the mean of ``diffs`` (at least 2)."""
    values = np.asarray(diffs, dtype=float)
    df = len(values) - 1
    t = T_95[max(k for k in T_95 if k <= df)]
    half = t * values.std(ddof=1) / np.sqrt(len(values))
    return float(values.mean() - half), float(values.mean() + half)


def verdict(claim: ClaimConfig, ratios: dict[str, dict[str, float]], health: dict[str, dict[str, dict]]) -> dict:
    """One claim's line: per-seed ratios of both rows, the paired differences, the interval,
    the verdict; for a reversed claim, both rows' depth spread per seed (0: flat depth)."""
    better, worse = ratios.get(claim.better, {}), ratios.get(claim.worse, {})
    seeds = sorted(set(better) & set(worse), key=int)
    line = {"claim": claim.claim, "better": claim.better, "worse": claim.worse, "source": claim.source,
            "paper": {"better": claim.paper_better, "worse": claim.paper_worse},
            "seeds": seeds, "better_ratio": {s: better[s] for s in seeds}, "worse_ratio": {s: worse[s] for s in seeds},
            "diff": {s: better[s] - worse[s] for s in seeds}}
    diverged = [s for s in seeds if not (np.isfinite(better[s]) and np.isfinite(worse[s]))]
    if diverged:
        return {**line, "verdict": f"no number on seed(s) {', '.join(diverged)} (a run diverged)", "mean_diff": None,
                "interval": None, "holds_on": None}
    if len(seeds) < 2:
        return {**line, "verdict": "not run" if not seeds else "one seed: no interval", "mean_diff": None,
                "interval": None, "holds_on": None}
    diffs = list(line["diff"].values())
    low, high = t_interval(diffs)
    judged = VERDICTS[0] if high < 0 else VERDICTS[1] if low > 0 else VERDICTS[2]
    line.update(mean_diff=float(np.mean(diffs)), interval=[low, high], verdict=judged,
                bootstrap_interval=list(bootstrap_interval(diffs)),
                holds_on=f"{sum(d < 0 for d in diffs)} of {len(diffs)}")
    if judged == VERDICTS[1]:
        line["spread"] = {row: {s: (health.get(row, {}).get(s) or {}).get("spread") for s in seeds}
                          for row in (claim.better, claim.worse)}
    return line


def verdict_table(claims: list[ClaimConfig], ratios: dict, health: dict) -> list[dict]:
    return [verdict(c, ratios, health) for c in claims]


def verdicts_markdown(lines: list[dict], labels: dict[str, str]) -> list[str]:
    if not lines:
        return []

    def cell(values: dict, spec: str) -> str:
        return ", ".join(format(v, spec) for v in values.values()) or "–"

    rows = []
    for v in lines:
        paper = v["paper"]
        paper_cell = (f"{paper['better']:.3f} vs {paper['worse']:.3f}" if paper["better"] is not None
                      and paper["worse"] is not None else "–")
        interval = (f"{v['mean_diff']:+.3f} [{v['interval'][0]:+.3f}, {v['interval'][1]:+.3f}]"
                    if v["interval"] else "–")
        note = v["verdict"]
        if v.get("spread"):
            note += "; depth spread per seed: " + "; ".join(
                f"{labels.get(row, row)} " + ", ".join("–" if x is None else f"{x:.2f}" for x in by_seed.values())
                for row, by_seed in v["spread"].items())
        rows.append(f"| {v['claim']} | {labels.get(v['better'], v['better'])} vs {labels.get(v['worse'], v['worse'])} "
                    f"| {paper_cell} | {cell(v['better_ratio'], '.3f')} vs {cell(v['worse_ratio'], '.3f')} "
                    f"| {cell(v['diff'], '+.3f')} | {interval} | {v['holds_on'] or '–'} | {note} |")
    return ["## Verdicts: the paper's claims", "",
            "Each claim is a pair of rows (better vs worse, as the paper has it), on the seeds both ran: the paper's "
            "abs_rel@60, ours per seed as a ratio to a constant, the paired differences (negative: the claim holds), "
            "their mean with a 90 % Student-t interval over seeds, on how many seeds it holds, the verdict.", "",
            "| claim | rows | paper | ours, per seed | difference, per seed | mean [90 % t interval] | holds on | verdict |",
            "|---|---|---|---|---|---|---|---|", *rows, ""]
