"""K seeds of one sampled config inside one Tune trial, judged together.

Each seed is a whole ``pipeline.train.driver.train`` in a thread of the trial's process, but only one
runs at a time: a seed runs until its next report (an evaluation), hands the turn on and waits.
When every seed has reported the same step, the trial reports their aggregate to Tune (ASHA and
PBT see one value per evaluation, as with one seed). At each hand-over the seed's global RNG
state (torch, numpy, random) is saved and at its next turn restored, so every seed trains
exactly as it would alone. A checkpoint of the trial is every seed's checkpoint side by side
(``seed<N>/``) with ``trial.json`` (which trial wrote it, with which values), so a restored or
PBT-cloned trial resumes every seed.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import torch

from dasp.inference import default_device
from pipeline.checkpoint import rng_state, set_rng_state
from pipeline.config import JobConfig
from pipeline.train.driver import train
from pipeline.train.runner import Session

TRIAL_FILE = "trial.json"  # in a trial checkpoint: the trial that wrote it and its values


def seed_folder(seed: int) -> str:
    return f"seed{seed}"


@dataclass
class SeedReport:
    """What one seed handed back at the end of its turn."""

    metrics: dict | None = None  # None: the seed's training returned (no further report)
    checkpoint: str | None = None  # a folder of the group's staging area, or None
    error: BaseException | None = None


@dataclass
class _Seat:
    job: JobConfig
    turn: threading.Event = field(default_factory=threading.Event)
    report: SeedReport | None = None
    done: bool = False


class SeedSession(Session):
    """A seed's view of the trial: its restored checkpoint, and a report that hands the turn back."""

    def __init__(self, group: "SeedGroup", index: int, device: str | None = None):
        self.device = torch.device(device) if device else default_device()
        self.group, self.index = group, index
        self.last_metrics: dict = {}

    def checkpoints(self) -> Iterator[str]:
        folder = self.group.restored_folder(self.index)
        if folder:
            yield folder

    def latest_checkpoint(self) -> str | None:
        return None  # the trial's checkpoints are Tune's; best.yaml, not a checkpoint, is the product

    def report(self, metrics: dict, checkpoint_dir: str | None) -> None:
        self.last_metrics = dict(metrics)
        self.group.hand_back(self.index, SeedReport(dict(metrics), self.group.stage(self.index, checkpoint_dir)))


STAGING_PREFIX = "dasp-seeds-"


@contextlib.contextmanager
def restored_copy(checkpoint) -> Iterator[str | None]:
    """A private copy of the trial checkpoint Tune hands the trial (``None``: none), for the
    seeds to restore from. ``as_directory`` of a local checkpoint is the member's own folder,
    and under PBT Ray may prune a cloned member's checkpoint while this trial's seeds are still
    reading it one turn after another: in the 2026-12-25 PBT search one seed of an exploited
    trial resumed at step 100 while the other found its folder gone and started from step 0."""
    if checkpoint is None:
        yield None
        return
    with tempfile.TemporaryDirectory(prefix=f"{STAGING_PREFIX}{os.getpid()}-restored-") as folder:
        yield checkpoint.to_directory(folder)


def remove_orphaned_staging(root: str | None = None) -> list[str]:
    """Remove the staging folders of trial processes that are gone: a trial that ASHA or a
    stopped search killed never reaches its ``finally``, and its folder held a seed's
    checkpoints (300-400 MB at the small protocol). A folder names its process's pid."""
    removed = []
    for folder in Path(root or tempfile.gettempdir()).glob(f"{STAGING_PREFIX}*-*"):
        pid = folder.name[len(STAGING_PREFIX):].split("-", 1)[0]
        if not pid.isdigit() or _alive(int(pid)):
            continue
        shutil.rmtree(folder, ignore_errors=True)
        removed.append(str(folder))
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


class SeedGroup:
    """Runs the jobs (one per seed) in turns; ``rounds()`` yields each evaluation's reports."""

    def __init__(self, jobs: list[JobConfig], parent_run_id: str | None, restored: str | None,
                 keep_checkpoints: bool = True):
        self.seats = [_Seat(job) for job in jobs]
        self.parent_run_id = parent_run_id
        self.restored = restored
        self.keep_checkpoints = keep_checkpoints
        self._back = threading.Event()
        if restored is not None:
            missing = [seed_folder(seat.job.seed) for seat in self.seats
                       if not (Path(restored) / seed_folder(seat.job.seed)).is_dir()]
            if missing:  # a seed would silently start again from step 0 beside the others
                raise RuntimeError(f"trial checkpoint {restored} lacks {', '.join(missing)}: "
                                   "every seed of the trial must resume from it")
        remove_orphaned_staging()
        self._staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-"))

    # -- called from the seed threads --------------------------------------------------------
    def restored_folder(self, index: int) -> str | None:
        if self.restored is None:
            return None
        return str(Path(self.restored) / seed_folder(self.seats[index].job.seed))  # checked in __init__

    def stage(self, index: int, checkpoint_dir: str | None) -> str | None:
        """Move a reported checkpoint out of the caller's temporary folder (it goes when report returns)."""
        if checkpoint_dir is None or not self.keep_checkpoints:
            return None
        target = self._staging / seed_folder(self.seats[index].job.seed)
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir(parents=True)
        for item in Path(checkpoint_dir).iterdir():
            shutil.move(str(item), target / item.name)
        return str(target)

    def hand_back(self, index: int, report: SeedReport) -> None:
        """End this seed's turn with ``report``; wait for its next turn with its RNG as it left it."""
        seat = self.seats[index]
        state = rng_state()
        seat.report = report
        seat.turn.clear()
        self._back.set()
        seat.turn.wait()
        set_rng_state(state)

    def _run_seat(self, index: int) -> None:
        seat = self.seats[index]
        seat.turn.wait()
        try:
            train(seat.job, parent_run_id=self.parent_run_id, session=SeedSession(self, index))
            seat.report = SeedReport()
        except BaseException as err:  # noqa: BLE001 - handed to the trial, which raises it
            seat.report = SeedReport(error=err)
        seat.done = True
        self._back.set()

    # -- the trial's thread -------------------------------------------------------------------
    def _turn(self, index: int) -> SeedReport:
        seat = self.seats[index]
        self._back.clear()
        seat.turn.set()
        self._back.wait()
        report, seat.report = seat.report, None
        if report.error is not None:
            raise RuntimeError(f"seed {seat.job.seed} of the trial failed: "
                               f"{type(report.error).__name__}: {report.error}") from report.error
        return report

    def rounds(self) -> Iterator[list[SeedReport]]:
        """Each evaluation of every seed, in seed order; ends when every seed's training returned."""
        for index in range(len(self.seats)):
            threading.Thread(target=self._run_seat, args=(index,), daemon=True,
                             name=f"seed{self.seats[index].job.seed}").start()
        try:
            while True:
                reports = [self._turn(i) for i, seat in enumerate(self.seats) if not seat.done]
                if all(r.metrics is None for r in reports):
                    return
                if any(r.metrics is None for r in reports):
                    raise RuntimeError("the trial's seeds stopped at different steps")
                steps = {r.metrics.get("step") for r in reports}
                if len(steps) != 1:
                    raise RuntimeError(f"the trial's seeds reported different steps: {sorted(steps)}")
                yield reports
        finally:
            shutil.rmtree(self._staging, ignore_errors=True)

    def checkpoint(self, reports: list[SeedReport], trial: dict) -> str | None:
        """A trial checkpoint folder of this round (every seed's, with ``trial.json``), or None
        when a seed reported none."""
        if any(r.checkpoint is None for r in reports):
            return None
        (self._staging / TRIAL_FILE).write_text(json.dumps(trial, sort_keys=True))
        return str(self._staging)
