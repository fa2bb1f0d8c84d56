"""The adversarial game's stabilisers (not in the paper; each is a ``GameConfig`` knob).

- :class:`FakePool`: D judges the generator's past outputs too (pix2pix / CycleGAN's
  ``ImagePool``, RNW and STEPS use 50), so it cannot chase G's latest move alone;
- :func:`r1_penalty`: gamma / 2 * E ||grad_x D(x)||^2 on the real priors (Mescheder et al.
  2018), which keeps D flat around the data, applied lazily every ``r1_every`` steps;
- :class:`GameGuard`: the game-health guard. It tracks the gap E[D(real)] - E[D(fake)] over
  a moving window, and while D wins outright (the window's mean gap above ``guard_gap``) it
  skips D's step, until the gap falls back below ``guard_release``.

An LSGAN discriminator at equilibrium (G matches the priors as far as D can tell) outputs
about 0.5 on both, so the gap is near 0; a D that wins outright has a gap near 1.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import torch

from dasp.config import GameConfig


class FakePool:
    """A history of ``size`` past fakes; :meth:`query` returns a batch in which each sample,
    once the pool is full, is with probability 1/2 swapped for a stored one (which the new
    sample replaces). ``size`` 0 returns the batch unchanged."""

    def __init__(self, size: int, generator: torch.Generator | None = None) -> None:
        self.size = size
        self.generator = generator
        self.items: list[torch.Tensor] = []

    def query(self, fakes: torch.Tensor) -> torch.Tensor:
        if self.size == 0:
            return fakes
        out = []
        for fake in fakes.detach():
            if len(self.items) < self.size:
                self.items.append(fake.clone())
                out.append(fake)
                continue
            if torch.rand((), generator=self.generator) < 0.5:
                j = int(torch.randint(len(self.items), (), generator=self.generator))
                out.append(self.items[j].to(fake.device))
                self.items[j] = fake.clone()
            else:
                out.append(fake)
        return torch.stack(out)


def r1_penalty(real_logits: torch.Tensor, real_inputs: torch.Tensor) -> torch.Tensor:
    """E_x ||d sum(D(x)) / d x||^2 over the batch (R1, Mescheder et al. 2018, Eq. 9), with the
    graph kept so that the penalty trains D. ``real_inputs`` must require grad."""
    (grad,) = torch.autograd.grad(real_logits.sum(), real_inputs, create_graph=True)
    return grad.pow(2).flatten(1).sum(1).mean()


@dataclass
class GameGuard:
    """Skips D's step while D wins outright (docs/DESIGN.md, "The game's stabilisers").

    ``observe(d_real, d_fake)`` after every D step (or skipped step) records the gap, and
    :attr:`engaged` says whether the next D step is skipped. Engages when the mean gap of a
    full window exceeds ``gap``; releases when it falls below ``release`` (hysteresis, so that
    the guard does not toggle every step). ``gap`` None turns the guard off.
    """

    gap: float | None
    release: float
    window: int
    engaged: bool = False
    gaps: deque = field(default_factory=deque)
    skipped: int = 0

    @classmethod
    def from_config(cls, cfg: GameConfig) -> "GameGuard":
        return cls(cfg.guard_gap, cfg.guard_release, cfg.guard_window)

    def mean_gap(self) -> float:
        return sum(self.gaps) / len(self.gaps) if self.gaps else 0.0

    def observe(self, d_real: float, d_fake: float) -> str | None:
        """Record one step's gap; returns "engaged" or "released" when the state changes."""
        self.gaps.append(d_real - d_fake)
        while len(self.gaps) > self.window:
            self.gaps.popleft()
        if self.gap is None or len(self.gaps) < self.window:
            return None
        mean = self.mean_gap()
        if not self.engaged and mean > self.gap:
            self.engaged = True
            return "engaged"
        if self.engaged and mean < self.release:
            self.engaged = False
            return "released"
        return None

    def state_dict(self) -> dict:
        return {"engaged": self.engaged, "gaps": list(self.gaps), "skipped": self.skipped}

    def load_state_dict(self, state: dict) -> None:
        self.engaged = bool(state["engaged"])
        self.gaps = deque(float(g) for g in state["gaps"])
        self.skipped = int(state["skipped"])


class Game:
    """The state the game keeps between steps: the fake pool, the guard and the step count
    that schedules the lazy R1 penalty. Built once per run and passed to every
    :func:`dasp.step.training_step`."""

    def __init__(self, cfg: GameConfig, generator: torch.Generator | None = None) -> None:
        self.cfg = cfg
        self.pool = FakePool(cfg.fake_pool_size, generator)
        self.guard = GameGuard.from_config(cfg)
        self.d_steps = 0
        self.event: str | None = None  # the guard's last change ("engaged" / "released"), per step

    def r1_due(self) -> bool:
        return self.cfg.r1_gamma > 0 and self.d_steps % self.cfg.r1_every == 0

    def noise(self, x: torch.Tensor) -> torch.Tensor:
        """Instance noise: the same Gaussian std on every map D sees (real and fake alike)."""
        if self.cfg.instance_noise <= 0:
            return x
        return x + self.cfg.instance_noise * torch.randn_like(x)

    def state_dict(self) -> dict:
        generator = self.pool.generator
        return {"guard": self.guard.state_dict(), "d_steps": self.d_steps,
                "pool": [t.cpu() for t in self.pool.items],
                "pool_generator": generator.get_state() if generator is not None else None}

    def load_state_dict(self, state: dict) -> None:
        self.guard.load_state_dict(state["guard"])
        self.d_steps = int(state["d_steps"])
        self.pool.items = list(state["pool"])
        if self.pool.generator is not None and state.get("pool_generator") is not None:
            self.pool.generator.set_state(state["pool_generator"])
