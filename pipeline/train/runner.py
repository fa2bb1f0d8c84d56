"""Where the training loop runs: a Ray Train worker, or this process (``num_workers: 0``); a
single-worker Tune trial's seeds run on :class:`pipeline.tune.seeds.SeedSession`.

Both give the loop the same few things: rank, world size, device, model preparation (DDP),
the latest checkpoint, ``report`` and an all-reduce for evaluation sums.
"""

from __future__ import annotations

import posixpath
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pyarrow.fs as pafs
import torch
import torch.distributed as dist

from dasp.inference import default_device


class Session:
    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    def prepare(self, module: torch.nn.Module) -> torch.nn.Module:
        return module.to(self.device)

    def checkpoints(self) -> Iterator[str]:
        """Local folders of the run's checkpoints, newest first (fetched one at a time)."""
        raise NotImplementedError

    def latest_checkpoint(self) -> str | None:
        return next(iter(self.checkpoints()), None)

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

    def prepare(self, module):
        import ray.train.torch

        # A module whose every parameter is used each step: no find_unused_parameters cost.
        return ray.train.torch.prepare_model(module, parallel_strategy_kwargs={"find_unused_parameters": False})

    def checkpoints(self) -> Iterator[str]:
        """Ray's latest checkpoint, then the older ones beside it in the run's storage
        (Ray names them ``checkpoint_<timestamp>``, so names sort by age)."""
        import ray.train

        latest = self._checkpoint
        if latest is None:
            return
        folder, name = posixpath.split(latest.path.rstrip("/"))
        infos = latest.filesystem.get_file_info(pafs.FileSelector(folder))
        older = sorted((i.path for i in infos if i.type == pafs.FileType.Directory
                        and posixpath.basename(i.path).startswith("checkpoint_")
                        and posixpath.basename(i.path) < name), reverse=True)
        for checkpoint in [latest, *(ray.train.Checkpoint(p, filesystem=latest.filesystem) for p in older)]:
            if isinstance(checkpoint.filesystem, pafs.LocalFileSystem):
                yield checkpoint.path  # read in place: a copy of ~300 MB per restart is not needed
            else:  # downloaded, and removed once the caller moves on (or closes this generator)
                with tempfile.TemporaryDirectory(prefix="dasp-resume-") as tmp:
                    yield checkpoint.to_directory(tmp)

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
        self.device = torch.device(device) if device else default_device()
        self.last_metrics: dict = {}
        for partial in self.run_dir.glob("checkpoint_*.partial"):  # a copy a crash cut short
            shutil.rmtree(partial, ignore_errors=True)
        found = self._checkpoints()
        self._count = int(found[-1].name.removeprefix("checkpoint_")) + 1 if found else 0

    def _checkpoints(self) -> list[Path]:
        """Complete checkpoint folders, oldest first (a folder is renamed into place whole)."""
        return sorted(p for p in self.run_dir.glob("checkpoint_*") if not p.name.endswith(".partial"))

    def checkpoints(self) -> Iterator[str]:
        yield from (str(p) for p in reversed(self._checkpoints()))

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
