"""The paper's learning-rate schedule (Sec. IV-A) as a pure function of the step.

Linear warm-up from ``lr_start`` to ``lr_peak`` over ``warmup_steps`` iterations, then
``lr_peak`` multiplied by ``decay_factor`` at every epoch listed in ``decay_epochs``
(the paper: 3e-5 -> 1e-4 over 500 iterations, halved at epoch 15).
"""

from __future__ import annotations

import torch

from dasp.config import OptimConfig


def linear_ramp(step: int | None, warmup_steps: int) -> float:
    """A loss weight's factor at ``step``: 0 -> 1 linearly over ``warmup_steps`` (1 without warm-up)."""
    if not warmup_steps or step is None:
        return 1.0
    return min(1.0, step / warmup_steps)


def lr_at(step: int, steps_per_epoch: int, cfg: OptimConfig) -> float:
    """Learning rate of the generator at optimisation step ``step`` (0-based)."""
    if step < cfg.warmup_steps:
        return cfg.lr_start + (cfg.lr_peak - cfg.lr_start) * step / cfg.warmup_steps
    epoch = step // max(1, steps_per_epoch)
    decays = sum(1 for e in cfg.decay_epochs if epoch >= e)
    return cfg.lr_peak * cfg.decay_factor**decays


def make_scheduler(
    optimizer: torch.optim.Optimizer, steps_per_epoch: int, cfg: OptimConfig, peak: float | None = None
) -> torch.optim.lr_scheduler.LambdaLR:
    """A LambdaLR stepping once per iteration: the optimiser's lr is ``peak`` (default
    ``lr_peak``) times lr_at(step) / lr_peak, so G and D share one warm-up and decay."""
    peak = cfg.lr_peak if peak is None else peak
    for group in optimizer.param_groups:
        group["lr"] = peak
        group["initial_lr"] = peak
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: lr_at(step, steps_per_epoch, cfg) / cfg.lr_peak
    )


def make_discriminator_scheduler(
    optimizer: torch.optim.Optimizer | None, steps_per_epoch: int, cfg: OptimConfig
) -> torch.optim.lr_scheduler.LambdaLR | None:
    """D's schedule: G's shape at peak ``lr_d`` (``lr_d_schedule: generator``), or None (constant)."""
    if optimizer is None or cfg.lr_d_schedule == "constant":
        return None
    return make_scheduler(optimizer, steps_per_epoch, cfg, peak=cfg.lr_d)
