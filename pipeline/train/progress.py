"""The trainer's progress line on rank 0: step, losses, lr, samples/s, data-wait share, ETA."""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass
class Progress:
    """Rank 0's progress line: step, losses, lr, samples/s, data-wait share, ETA."""

    total: int
    batch_size: int
    world: int
    start_step: int
    t_start: float = 0.0
    data_time: float = 0.0
    step_time: float = 0.0

    def samples_per_s(self, step: int) -> float:
        done = step + 1 - self.start_step
        return done * self.batch_size * self.world / max(time.perf_counter() - self.t_start, 1e-9)

    def data_wait_frac(self) -> float:
        return self.data_time / max(self.step_time, 1e-9)

    def line(self, stage: str, step: int, losses: dict, lr: float) -> str:
        elapsed = time.perf_counter() - self.t_start
        rate = self.samples_per_s(step)
        eta = (self.total - step - 1) * elapsed / max(step + 1 - self.start_step, 1)
        wait = 100 * self.data_wait_frac()
        terms = " ".join(f"{k.removeprefix('loss_')}={v:.4f}" for k, v in losses.items() if k.startswith("loss_"))
        return (f"[{stage}] step {step + 1}/{self.total} | {terms} | lr {lr:.2e} | "
                f"{rate:.1f} samples/s | data wait {wait:.0f}% | ETA {eta:.0f}s")
