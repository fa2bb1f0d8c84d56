"""Where the training loop runs: a Ray Train worker, or this process (``num_workers: 0``).

Both give the loop the same few things: rank, world size, device, model preparation (DDP),
the latest checkpoint, ``report`` and an all-reduce for evaluation sums.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import torch
import torch.distributed as dist


class Session:
    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    def prepare(self, module: torch.nn.Module) -> torch.nn.Module:
        return module.to(self.device)

    def latest_checkpoint(self) -> str | None:
        raise NotImplementedError

    def report(self, metrics: dict, checkpoint_dir: str | None) -> None:
        raise NotImplementedError

    def all_reduce(self, tensor: torch.Tensor) -> torch.Tensor:
        if dist.is_available() and dist.is_initialized():
            dist.all_reduce(tensor)
        return tensor


class RaySession(Session):
    """Inside a Ray Train V2 worker."""

    def __init__(self):
        import ray.train
        import ray.train.torch

        ctx = ray.train.get_context()
        self.rank = ctx.get_world_rank()
        self.world_size = ctx.get_world_size()
        self.device = ray.train.torch.get_device()
        self._checkpoint = ray.train.get_checkpoint()
        self._tmp = None

    def prepare(self, module):
        import ray.train.torch

        # A module whose every parameter is used each step: no find_unused_parameters cost.
        return ray.train.torch.prepare_model(module, parallel_strategy_kwargs={"find_unused_parameters": False})

    def latest_checkpoint(self) -> str | None:
        if self._checkpoint is None:
            return None
        self._tmp = self._checkpoint.to_directory()
        return self._tmp

    def report(self, metrics: dict, checkpoint_dir: str | None) -> None:
        import ray.train

        checkpoint = ray.train.Checkpoint.from_directory(checkpoint_dir) if checkpoint_dir else None
        ray.train.report(metrics, checkpoint=checkpoint)


class LocalSession(Session):
    """This process, with checkpoints under ``<run_dir>/checkpoint_NNNNNN`` (local paths only)."""

    def __init__(self, run_dir: str, keep: int = 2, device: str | None = None):
        if "://" in run_dir:
            raise ValueError("train.num_workers=0 (in-process) needs a local storage_path")
        self.run_dir = Path(run_dir)
        self.keep = keep
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.last_metrics: dict = {}
        self._count = len(self._checkpoints())

    def _checkpoints(self) -> list[Path]:
        return sorted(self.run_dir.glob("checkpoint_*"))

    def latest_checkpoint(self) -> str | None:
        found = [p for p in self._checkpoints() if (p / "checkpoint.pt").exists()]
        return str(found[-1]) if found else None

    def report(self, metrics: dict, checkpoint_dir: str | None) -> None:
        self.last_metrics = dict(metrics)
        if checkpoint_dir is None:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        target = self.run_dir / f"checkpoint_{self._count:06d}"
        self._count += 1
        partial = target.with_name(target.name + ".partial")
        shutil.copytree(checkpoint_dir, partial)
        partial.rename(target)
        for old in self._checkpoints()[: -self.keep]:
            shutil.rmtree(old, ignore_errors=True)
