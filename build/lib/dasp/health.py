"""Learning-health signals: is the depth net learning, or has it collapsed?

A self-supervised depth net can sit at a constant map (flat depth) or at a saturated sigmoid
(disparity pinned at 0 or 1) while its losses look fine. These signals expose both:

- ``spread``: mean over frames of std / mean of the predicted depth (0 for a flat map);
- ``saturated``: share of disparity pixels with sigmoid > 0.99 or < 0.01;
- ``log_corr``: Pearson correlation of log predicted depth with log GT over valid pixels,
  per frame, averaged (1 for a prediction proportional to GT);
- ``const_abs_rel``: abs_rel of a constant predictor on the same frames (the floor of a curve).
"""

from __future__ import annotations

import numpy as np
import torch

from dasp.metrics import compute_depth_metrics

SATURATION = (0.01, 0.99)
FLAT_SPREAD = 0.02  # below this the map is called flat (measured: 0.0 to 0.01 for collapsed runs)
SATURATED_SHARE = 0.99  # above this the disparity is called saturated (see collapse_reason)


def depth_spread(depth: np.ndarray) -> float:
    """Mean over frames (N x H x W) of std / mean."""
    d = np.asarray(depth, dtype=np.float64).reshape(len(depth), -1)
    return float(np.mean(d.std(1) / np.maximum(d.mean(1), 1e-12)))


def saturated_share(disp) -> float:
    """Share of sigmoid-disparity pixels outside (0.01, 0.99)."""
    d = torch.as_tensor(disp)
    return float(((d < SATURATION[0]) | (d > SATURATION[1])).float().mean())


def sigmoid_of_depth(depth, min_depth: float, max_depth: float) -> torch.Tensor:
    """The sigmoid disparity that :func:`dasp.geometry.disp_to_depth` maps to ``depth``."""
    d = torch.as_tensor(depth, dtype=torch.float64)
    return (1 / d - 1 / max_depth) / (1 / min_depth - 1 / max_depth)


def log_correlation(depth: np.ndarray, gt: np.ndarray, min_depth: float = 1e-3, cap: float = 60.0) -> float:
    """Mean over frames of corr(log pred, log gt) on pixels with min_depth < gt < cap."""
    corrs = []
    for p, g in zip(np.asarray(depth), np.asarray(gt), strict=True):
        p = np.asarray(p, np.float64).reshape(g.shape)
        valid = (g > min_depth) & (g < cap) & (p > 0)
        lp, lg = np.log(p[valid]), np.log(g[valid])
        if lp.size < 2 or lp.std() == 0 or lg.std() == 0:
            corrs.append(0.0)
            continue
        corrs.append(float(np.corrcoef(lp, lg)[0, 1]))
    return float(np.mean(corrs))


def constant_abs_rel(gt: np.ndarray, min_depth: float = 1e-3, cap: float = 60.0) -> float:
    """abs_rel of a constant-depth predictor under median scaling, averaged over frames."""
    return float(np.mean([compute_depth_metrics(g, np.ones_like(g), min_depth, cap)["abs_rel"] for g in gt]))


def depth_health(depth: np.ndarray, gt: np.ndarray, disp=None, min_depth: float = 1e-3, cap: float = 60.0) -> dict:
    """All signals for predicted depth N x H x W at GT's size, GT N x H x W, sigmoid ``disp``."""
    out = {
        "spread": depth_spread(depth),
        "log_corr": log_correlation(depth, gt, min_depth, cap),
        "const_abs_rel": constant_abs_rel(gt, min_depth, cap),
    }
    if disp is not None:
        out["saturated"] = saturated_share(disp)
    return out


def collapse_reason(signals: dict) -> str | None:
    """'flat' (or 'saturated', a flat map pinned at the sigmoid's end) when the predicted depth
    has collapsed, else None.

    Saturation alone is not a collapse: with metric depth (loss.lambda_velocity) and
    min_depth 0.1, every pixel beyond 10 m has a sigmoid below 0.01, which was 60-75 % of the
    pixels of the nets that learned in docs/learning.md, and all of them at init_depth 10 m.
    """
    if signals.get("spread", 1.0) >= FLAT_SPREAD:
        return None
    return "saturated" if signals.get("saturated", 0.0) > SATURATED_SHARE else "flat"
