"""Evaluation with the RNW/STEPS protocol (docs/DESIGN.md): single-frame inference on night test
windows, every sample exactly once across ranks, the 7 metrics per image at each depth cap,
averaged over images.

Predict with :class:`dasp.inference.DepthPredictor` (the one prediction path): the image is
resized to the training size, the disparity resized back bilinearly (Monodepth2's protocol) and
turned into depth; then, at the ground-truth size, keep min_depth < gt < cap, median-scale per
image, clip, and compute (``dasp.metrics``). :func:`evaluate_job` is ``dasp eval`` as a job: the
table printed and logged as an MLflow run of its own.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from dasp import health
from dasp.config import MethodConfig
from dasp.inference import DepthPredictor
from dasp.metrics import (
    METRIC_NAMES,
    MetricAccumulator,
    compute_depth_metrics,
    format_metrics_table,
)
from pipeline import tracking
from pipeline.checkpoint import fetched
from pipeline.config import EvalConfig, JobConfig
from pipeline.shards import ReaderConfig, eval_loader
from pipeline.viz import colorize_depth, contact_sheet


@dataclass
class EvalResult:
    metrics: dict[float, dict[str, float]]  # cap -> metric -> mean over images
    count: int
    picture: np.ndarray | None = None  # image | prediction | GT contact sheet (uint8)
    keys: list[str] = field(default_factory=list)
    health: dict[str, float] = field(default_factory=dict)  # dasp.health signals, mean over images
    run_id: str | None = None  # the MLflow run it was logged to (evaluate_job)

    def flat_metrics(self, prefix: str = "") -> dict[str, float]:
        flat = {f"{prefix}{name}_{cap:g}": value for cap, m in self.metrics.items() for name, value in m.items()}
        return flat | {f"{prefix}{name}": value for name, value in self.health.items()}

    def collapse(self) -> str | None:
        """'flat' or 'saturated' when the predicted depth has collapsed (dasp.health), else None."""
        return health.collapse_reason(self.health) if self.health else None

    def table(self, title: str = "") -> str:
        return format_metrics_table({f"{cap:g}": m for cap, m in self.metrics.items()}, method=title or "model")

    def to_json(self) -> str:
        return json.dumps({"count": self.count, "metrics": {f"{c:g}": m for c, m in self.metrics.items()}}, indent=2)


@torch.no_grad()
def evaluate_predictions(
    predict, loader, eval_cfg: EvalConfig, max_samples: int | None = None, num_pictures: int = 0,
    all_reduce=None, device=None, depth_range: tuple[float, float] | None = None,
) -> EvalResult:
    """Score ``predict(images B3HW) -> depth B1hw`` on a loader of test windows with GT depth.

    Beside the metrics, the learning-health signals of :mod:`dasp.health` per image, averaged:
    spread, log_corr and each cap's constant-predictor abs_rel; with ``depth_range`` (the
    net's min/max depth) also the share of saturated sigmoid disparity."""
    caps = list(eval_cfg.caps)
    per_cap = {cap: MetricAccumulator() for cap in caps}
    names = ["spread", "log_corr"] + [f"const_abs_rel_{cap:g}" for cap in caps]
    names += ["saturated"] if depth_range else []
    signals = MetricAccumulator(names)
    count = 0
    pictures, keys = [], []
    for batch in loader:
        if "depth" not in batch:
            raise ValueError(f"evaluation needs ground-truth depth; batch of {batch.get('key')} has none")
        target = batch["frames"][:, batch["frames"].shape[1] // 2] if batch["frames"].dim() == 5 else batch["frames"]
        images = target.to(device) if device is not None else target
        pred = predict(images).float().cpu()
        gt_all = batch["depth"].float()
        for i in range(pred.shape[0]):
            if max_samples is not None and count >= max_samples:
                break
            gt = gt_all[i, 0]
            p = F.interpolate(pred[i : i + 1], gt.shape, mode="nearest")[0, 0]
            gt_np, p_np = gt.numpy(), p.numpy()
            for cap in caps:
                per_cap[cap].add(compute_depth_metrics(gt_np, p_np, eval_cfg.min_depth, cap))
            image = {"spread": health.depth_spread(p_np[None]),
                     "log_corr": health.log_correlation(p_np[None], gt_np[None], eval_cfg.min_depth, max(caps))}
            image |= {f"const_abs_rel_{cap:g}": health.constant_abs_rel(gt_np[None], eval_cfg.min_depth, cap)
                      for cap in caps}
            if depth_range:
                image["saturated"] = health.saturated_share(health.sigmoid_of_depth(pred[i], *depth_range))
            signals.add(image)
            count += 1
            keys.append(batch["key"][i])
            if len(pictures) < num_pictures:
                pictures.append((target[i].cpu(), p, gt))
        if max_samples is not None and count >= max_samples:
            break
    if all_reduce is not None:
        per_cap = {cap: MetricAccumulator.from_tensor(all_reduce(acc.to_tensor())) for cap, acc in per_cap.items()}
        signals = MetricAccumulator.from_tensor(all_reduce(signals.to_tensor()), names)
    count = per_cap[caps[0]].count
    # An empty split scores zeros rather than raising, as before (callers check ``count``).
    metrics = {cap: acc.mean() if acc.count else dict.fromkeys(METRIC_NAMES, 0.0) for cap, acc in per_cap.items()}
    return EvalResult(metrics, count, _picture_sheet(pictures, max(caps)) if pictures else None, keys,
                      signals.mean() if signals.count else {})


def _picture_sheet(pictures, max_depth: float) -> np.ndarray:
    rows = []
    for image, pred, gt in pictures:
        rgb = (image.permute(1, 2, 0).clamp(0, 1).numpy() * 255).astype(np.uint8)
        gt_np = gt.numpy()
        valid = gt_np > 0
        scale = np.median(gt_np[valid]) / max(np.median(pred.numpy()[valid]), 1e-6) if valid.any() else 1.0
        pred_img = colorize_depth(np.clip(pred.numpy() * scale, 0, max_depth), max_depth=max_depth)
        rows.append([rgb, _resize_like(pred_img, rgb), _resize_like(colorize_depth(gt_np, max_depth=max_depth), rgb)])
    return contact_sheet(rows, labels=[["image", "prediction (median-scaled)", "ground truth"]])


def _resize_like(img: np.ndarray, ref: np.ndarray) -> np.ndarray:
    if img.shape[:2] == ref.shape[:2]:
        return img
    t = torch.from_numpy(img).permute(2, 0, 1)[None].float()
    return F.interpolate(t, ref.shape[:2], mode="nearest")[0].permute(1, 2, 0).byte().numpy()


@dataclass(frozen=True)
class EvalFrames:
    """The frames a depth net is scored on: ``split`` of a window dataset, of ``domain`` (None:
    every domain), at most ``max_samples`` of them over all ranks."""

    url: str
    split: str
    domain: str | None = None
    max_samples: int | None = None
    reader_cfg: ReaderConfig | None = None


@dataclass(frozen=True)
class OneProcess:
    """The rank share of a lone process; a runner's session (``pipeline.train.runner``) has the
    same three attributes, its ranks each scoring their share and summing through ``all_reduce``."""

    rank: int = 0
    world_size: int = 1
    all_reduce: Any = None


def evaluate_depth_net(depth_net, frames: EvalFrames, method: MethodConfig, eval_cfg: EvalConfig,
                       share=OneProcess(), device=None, num_pictures: int = 0) -> EvalResult:
    """Score a depth net on ``frames``; each rank of ``share`` scores its part, gathered."""
    device = device or next(depth_net.parameters()).device
    was_training = depth_net.training
    # The one prediction path (validation, `dasp eval`, the study, serving): DepthPredictor.
    predictor = DepthPredictor(depth_net, method.model.min_depth, method.model.max_depth, device,
                               method.model.height, method.model.width)
    loader = eval_loader(frames.url, split=frames.split, rank=share.rank, world_size=share.world_size,
                         batch_size=eval_cfg.batch_size, reader_cfg=frames.reader_cfg, domain=frames.domain)
    per_rank = None if frames.max_samples is None else max(1, frames.max_samples // share.world_size)
    try:
        return evaluate_predictions(lambda x: predictor(x)[0], loader, eval_cfg,
                                    per_rank, num_pictures, share.all_reduce, device,
                                    depth_range=(method.model.min_depth, method.model.max_depth))
    finally:
        depth_net.train(was_training)


def evaluate_checkpoint(checkpoint: str, dataset_url: str, split: str = "test",
                        eval_cfg: EvalConfig | None = None, device: str | None = None,
                        domain: str | None = "night", tracking_uri: str | None = None) -> EvalResult:
    """``dasp eval``: a training checkpoint file/dir or a Monodepth2 folder, on one process,
    on the ``domain`` windows of ``split`` (None: every domain)."""
    eval_cfg = eval_cfg or EvalConfig()
    with fetched(checkpoint, tracking_uri=tracking_uri) as local:
        predictor = DepthPredictor.load(local, device=device)
    loader = eval_loader(dataset_url, split=split, rank=0, world_size=1, batch_size=eval_cfg.batch_size,
                         domain=domain)
    return evaluate_predictions(lambda x: predictor(x)[0], loader, eval_cfg,
                                num_pictures=eval_cfg.num_pictures, device=predictor.device,
                                depth_range=(predictor.min_depth, predictor.max_depth))


def evaluate_job(job: JobConfig, checkpoint: str, data_url: str, split: str = "test",
                 name: str | None = None, log: bool = True, title: str = "",
                 domain: str = "night") -> EvalResult:
    """Evaluate, print the paper-style table, and log it (and the pictures) to MLflow."""
    job = job.resolved()
    result = evaluate_checkpoint(checkpoint, data_url, split, job.eval, domain=domain,
                                 tracking_uri=job.tracking.tracking_uri)
    print(result.table(title or os.path.basename(os.path.dirname(os.path.abspath(checkpoint)))))
    print(f"({result.count} images, split {split}/{domain} of {data_url})")
    if log and job.tracking.enabled:
        run_name = name or f"eval-{os.path.basename(os.path.normpath(checkpoint))}"
        spec = tracking.RunSpec(
            run_name, f"eval/{run_name}/{split}/{domain}",
            params={"checkpoint": checkpoint, "data": data_url, "split": split, "domain": domain,
                    "eval.caps": job.eval.caps, "eval.min_depth": job.eval.min_depth},
            tags={"stage": "eval"}, resume=False, datasets=[(data_url, "evaluation")],
            description=f"Evaluation of {checkpoint} on the {split}/{domain} windows of {data_url}: "
                        f"abs_rel@60 {result.metrics.get(60.0, {}).get('abs_rel', float('nan')):.4f} "
                        f"over {result.count} images.")
        with tracking.run(job.tracking.tracking_uri, job.tracking.experiment, spec,
                          artifact_location=job.tracking.artifact_location) as logger:
            logger.metrics({f"test/{k}": v for k, v in result.flat_metrics().items()}, step=0)
            logger.text(result.table(), "eval/table.md")
            logger.text(result.to_json(), "eval/metrics.json")
            if result.picture is not None:
                logger.image(result.picture, "depth/test.png")
        result.run_id = logger.run_id
    return result
