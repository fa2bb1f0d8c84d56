"""Depth metrics with the evaluation protocol RNW and STEPS use (docs/DESIGN.md, "Evaluation protocol").

Per image: resize the prediction to the ground truth's size (nearest neighbour), keep pixels
with min_depth < gt < max_depth, scale by median(gt) / median(pred) over them, clip to
[min_depth, max_depth], compute the seven metrics. Per-image values are then averaged.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import torch
import torch.nn.functional as F

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
_HEADERS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")


def _to_numpy_2d(x, name: str) -> np.ndarray:
    if torch.is_tensor(x):
        x = x.detach().cpu().double().numpy()
    x = np.asarray(x, dtype=np.float64)
    # Leading singleton dims only, so that a 1 x N map stays 2-D.
    while x.ndim > 2 and x.shape[0] == 1:
        x = x[0]
    if x.ndim != 2:
        raise ValueError(
            f"{name} must be one H x W map (singleton dims allowed), got shape {x.shape}"
        )
    return x


def resize_nearest(pred, gt_shape: tuple[int, int]):
    """Nearest-neighbour resize of an H x W map (numpy or torch) to ``gt_shape``, same type out.

    Source index = floor(dst * in / out), the rule of OpenCV's INTER_NEAREST that RNW uses.
    """
    as_numpy = not torch.is_tensor(pred)
    t = torch.as_tensor(np.asarray(pred)) if as_numpy else pred
    squeezed = t.reshape(t.shape[-2:])
    out = F.interpolate(squeezed[None, None].double(), size=tuple(gt_shape), mode="nearest")[0, 0]
    if as_numpy:
        return out.numpy().astype(np.asarray(pred).dtype)
    return out.to(pred.dtype)


def compute_depth_metrics(
    gt, pred, min_depth: float, max_depth: float, median_scaling: bool = True
) -> dict[str, float]:
    """The seven metrics of one image. ``gt`` in metres (0 = no measurement), ``pred`` a
    relative depth; both H x W (numpy or torch). A ``pred`` of another size is first resized
    to gt's by nearest neighbour. ``median_scaling`` (the protocol) can be turned off for
    metric-scale predictions.
    """
    gt = _to_numpy_2d(gt, "gt")
    pred = _to_numpy_2d(pred, "pred")
    if pred.shape != gt.shape:
        pred = resize_nearest(pred, gt.shape)
    valid = (gt > min_depth) & (gt < max_depth)
    if not valid.any():
        raise ValueError(f"no ground-truth pixel lies in ({min_depth}, {max_depth})")
    g, p = gt[valid], pred[valid]
    if median_scaling:
        p = p * (np.median(g) / np.median(p))
    p = np.clip(p, min_depth, max_depth)

    thresh = np.maximum(g / p, p / g)
    return {
        "abs_rel": float(np.mean(np.abs(g - p) / g)),
        "sq_rel": float(np.mean((g - p) ** 2 / g)),
        "rmse": float(np.sqrt(np.mean((g - p) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


class MetricAccumulator:
    """Mean of per-image metric dicts. The state is sums and a count, so the accumulators of
    several ranks merge exactly (``merge``, or all-reduce ``to_tensor()`` and ``from_tensor``)."""

    def __init__(self, names: Iterable[str] = METRIC_NAMES):
        self.names = tuple(names)
        self.sums = {k: 0.0 for k in self.names}
        self.count = 0

    def add(self, metrics: Mapping[str, float]) -> None:
        missing = [k for k in self.names if k not in metrics]
        if missing:
            raise KeyError(f"metrics dict lacks {missing}")
        for k in self.names:
            self.sums[k] += float(metrics[k])
        self.count += 1

    def merge(self, other: "MetricAccumulator") -> "MetricAccumulator":
        if other.names != self.names:
            raise ValueError(f"cannot merge accumulators of {other.names} into {self.names}")
        for k in self.names:
            self.sums[k] += other.sums[k]
        self.count += other.count
        return self

    def state_dict(self) -> dict:
        return {"names": list(self.names), "sums": dict(self.sums), "count": self.count}

    @classmethod
    def from_state_dict(cls, state: Mapping) -> "MetricAccumulator":
        acc = cls(state["names"])
        acc.sums = {k: float(state["sums"][k]) for k in acc.names}
        acc.count = int(state["count"])
        return acc

    def to_tensor(self, device=None) -> torch.Tensor:
        """float64 [count, sum_1, ..., sum_n], for ``torch.distributed.all_reduce`` (SUM)."""
        return torch.tensor(
            [self.count] + [self.sums[k] for k in self.names], dtype=torch.float64, device=device
        )

    @classmethod
    def from_tensor(
        cls, t: torch.Tensor, names: Iterable[str] = METRIC_NAMES
    ) -> "MetricAccumulator":
        acc = cls(names)
        values = t.detach().cpu().tolist()
        acc.count = int(round(values[0]))
        if len(values) != len(acc.names) + 1:
            raise ValueError(f"expected {len(acc.names) + 1} values, got {len(values)}")
        acc.sums = dict(zip(acc.names, values[1:], strict=True))
        return acc

    def mean(self) -> dict[str, float]:
        if self.count == 0:
            raise ValueError("no image was added")
        return {k: self.sums[k] / self.count for k in self.names}


def format_metrics_table(results: Mapping, method: str = "DASP") -> str:
    """Paper-style Markdown table (Table I's columns) from ``{cap_in_metres: metrics}``."""
    header = "| Method | Cap | " + " | ".join(_HEADERS) + " |"
    rule = "|" + "---|" * (len(_HEADERS) + 2)
    rows = [header, rule]
    for cap, m in results.items():
        values = " | ".join(f"{m[k]:.3f}" for k in METRIC_NAMES)
        rows.append(f"| {method} | {cap} m | {values} |")
    return "\n".join(rows)
