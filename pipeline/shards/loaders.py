"""The training and evaluation loaders over a dataset's manifest-listed shards.

**Training** (:func:`train_loader`, :func:`prior_train_loader`) is a plain webdataset
``DataPipeline`` run inside a torch ``DataLoader(batch_size=None)``:

    ResampledShards(urls, deterministic, seed)   # resampled=True: an endless shard stream
    -> nodesplitter                               # wds.split_by_node (or explicit rank)
    -> wds.split_by_worker
    -> tar expansion (shards/tar_stream.py, errors name shard URL + sample key)
    -> shuffle buffer (of encoded samples) -> decode + checks -> batched(partial=False)
    .with_epoch(ceil(steps_per_epoch / num_workers))

and the loader yields exactly ``steps_per_epoch`` batches per epoch on every rank, so DDP
ranks never run an uneven number of steps (which deadlocks). ``len(loader)`` is that number.

*Rank and world size.* With ``rank=None`` (the default, and what a Ray Train worker uses),
``webdataset.split_by_node`` picks them up through ``webdataset.utils.pytorch_worker_info``:
the ``RANK``/``WORLD_SIZE`` environment variables if set, else ``torch.distributed``
(``get_rank()``/``get_world_size()``) once the process group is initialised — so build the
loader after ``init_process_group`` (Ray Train does that before the train function runs).
Passing ``rank`` and ``world_size`` explicitly uses our own splitter instead (tests simulate
ranks in one process that way). Each (rank, worker) also gets its own shard-sampling seed.

**Evaluation** (:func:`eval_loader`) is finite and exact: the manifest's shards of a split,
in manifest order, form one global sample order; rank ``r`` of ``W`` gets the contiguous
range ``[r*N//W, (r+1)*N//W)`` of it (so also when there are fewer shards than ranks), and
reads only the shards that range touches. Within a rank, DataLoader workers take that
rank's shard segments round-robin. Every sample is seen exactly once across ranks (unless
the skip policy dropped a bad one, which is counted).

**Bad input** raises :class:`ShardError` naming the shard URL and the sample key. With
``ReaderConfig.on_error="skip"`` bad samples (and unreadable shard remainders) are skipped
and counted in ``loader.skips`` (a :class:`SkipCounter`, summed over DataLoader workers);
the loader raises :class:`SkipLimitExceeded` once
``bad > max_skip_fraction * max(seen, min_samples_for_fraction)``, and at the end of a
finite pass once ``bad > max_skip_fraction * seen``.

Batches are in the format of :mod:`pipeline.shards.decode`.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Optional

import torch
import webdataset as wds
from torch.utils.data import DataLoader, IterableDataset

from pipeline import storage
from pipeline.shards.decode import (
    collate_priors,
    collate_windows,
    decode_prior,
    decode_window,
    iter_tar_samples,
    open_shard,
)
from pipeline.shards.manifest import DatasetError, read_manifest, require_samples, select_shards
from pipeline.shards.reader_config import ReaderConfig
from pipeline.shards.schema import ShardError, ShardInfo
from pipeline.shards.skips import SkipCounter

# The prime that separates seeds: a shuffle's per-epoch salt here, and in the trainer the
# stride that gives a restart it cannot resume exactly (on another number of ranks) seeds no
# earlier start drew.
SEED_PRIME = 7919

class _State:
    """Per-process reader state shared by the pipeline stages (copied into each worker)."""

    def __init__(self, cfg: ReaderConfig):
        self.cfg = cfg
        self.counter = SkipCounter()
        self.epoch = 0

    def handle(self, err: ShardError) -> None:
        """Fail, or count a skip (and fail past the fraction)."""
        if self.cfg.on_error == "fail":
            raise err
        self.counter.add_bad(err)
        self.counter.check(self.cfg)


def _worker_id() -> int:
    info = torch.utils.data.get_worker_info()
    return info.id if info is not None else 0


def _expand_stage(src: Iterable[dict[str, Any]], state: _State) -> Iterator[dict[str, Any]]:
    """Pipeline stage: dict(url=..., [start, end, expected]) -> raw samples. An object-store
    shard is opened while the one before it is read (its first blocks fetched too), so that
    a shard boundary does not stall decoding for a request's latency."""
    items = iter(src)
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="dasp-next-shard") as pool:
        item = next(items, None)
        ahead = _open_ahead(pool, item)  # the opening of the next shard not yet read
        try:
            while item is not None:
                current = ahead
                following = next(items, None)
                ahead = _open_ahead(pool, following)
                try:
                    yield from iter_tar_samples(
                        item["url"], item.get("start", 0), item.get("end"), item.get("expected"),
                        stream=current.result() if current is not None else None,
                    )
                except ShardError as err:
                    state.handle(err)  # raises under "fail"; counts and goes to the next shard
                item = following
        finally:
            if ahead is not None:  # opened for a shard that is never read: close it once open
                ahead.add_done_callback(_close_opened)


def _open_ahead(pool, item: Optional[dict[str, Any]]):
    """A future of the item's opened stream (object stores), or None: local files open at once."""
    if item is None or storage.is_local(item["url"]):
        return None
    return pool.submit(open_shard, item["url"])


def _close_opened(future) -> None:
    if future.exception() is None:
        future.result().close()


def _decode_stage(src, state: _State, decode: Callable[[dict], dict]):
    for sample in src:
        try:
            out = decode(sample)
        except ShardError as err:
            state.handle(err)
            continue
        state.counter.add_good()
        yield out


def _batch_stage(src, state: _State, batch_size: int, collate, partial: bool):
    batch: list = []
    for sample in src:
        batch.append(sample)
        if len(batch) == batch_size:
            out = collate(batch)
            out["_stats"] = ((state.epoch, _worker_id()), state.counter.snapshot())
            yield out
            batch = []
    if batch and partial:
        out = collate(batch)
        out["_stats"] = ((state.epoch, _worker_id()), state.counter.snapshot())
        yield out


def _seeded_shuffle(src, bufsize: int, seed: int, rank: int, state: _State):
    if bufsize <= 1:
        yield from src
        return
    s = wds.utils.make_seed(seed, rank, _worker_id(), state.epoch, SEED_PRIME)
    yield from wds.shuffle(bufsize, initial=max(1, bufsize // 4), seed=s)(src)


# ---------------------------------------------------------------------------------------
# node splitting and worker setup


def _split_by_rank(src, rank: int, world_size: int):
    """Explicit-rank node splitter (the same slicing as wds.split_by_node)."""
    if world_size > 1:
        yield from (x for i, x in enumerate(src) if i % world_size == rank)
    else:
        yield from src


def _resolve_rank(rank: Optional[int], world_size: Optional[int]) -> tuple[int, int]:
    if (rank is None) != (world_size is None):
        raise ValueError("pass both rank and world_size, or neither")
    if rank is not None:
        if not 0 <= rank < world_size:  # type: ignore[operator]
            raise ValueError(f"rank {rank} is outside world_size {world_size}")
        return rank, world_size  # type: ignore[return-value]
    r, ws, _, _ = wds.utils.pytorch_worker_info()
    return r, ws


def _worker_seed(rank: int) -> int:
    return rank * 1000 + _worker_id()


def _worker_init(_worker: int) -> None:
    torch.set_num_threads(1)


class _Loader:
    """Common iteration: a DataLoader over a webdataset pipeline, with skip accounting."""

    def __init__(self, pipeline, state: _State, num_workers: int, output: Callable, steps: Optional[int], resampler=None):
        self.pipeline = pipeline
        self.state = state
        self.num_workers = num_workers
        self.output = output
        self.steps = steps
        self.resampler = resampler
        self.epoch = -1
        self.skips = SkipCounter()

    def set_epoch(self, epoch: int) -> None:
        """The next iteration runs as ``epoch`` (reseeds shard sampling and shuffling)."""
        self.epoch = epoch - 1

    def _dataloader(self) -> DataLoader:
        kw: dict[str, Any] = {}
        if self.num_workers > 0:
            kw = dict(worker_init_fn=_worker_init, prefetch_factor=2, persistent_workers=False)
        return DataLoader(self.pipeline, batch_size=None, num_workers=self.num_workers, **kw)

    def __iter__(self):
        self.epoch += 1
        # Fresh per-epoch counters; forked workers copy this state.
        self.state.counter = SkipCounter()
        self.state.epoch = self.epoch
        if self.resampler is not None:
            self.resampler.epoch = self.epoch - 1  # ResampledShards increments it per __iter__
        it = iter(self._dataloader())
        n = 0
        try:
            while self.steps is None or n < self.steps:
                try:
                    batch = next(it)
                except StopIteration:
                    if self.steps is not None:
                        raise DatasetError(
                            f"the data ran out after {n} of {self.steps} batches "
                            "(too many samples skipped?)"
                        ) from None
                    break
                part, snap = batch.pop("_stats")
                self.skips.merge_part(tuple(part), snap)
                self.skips.check(self.state.cfg)
                n += 1
                yield self.output(batch)
            if self.steps is None:
                self.skips.check(self.state.cfg, final=True)
        finally:
            del it


class TrainLoader(_Loader):
    """``steps_per_epoch`` batches per epoch on every rank; ``len()`` is that number."""

    def __len__(self) -> int:
        return int(self.steps)  # type: ignore[arg-type]


class EvalLoader(_Loader):
    """Every sample of the split exactly once across ranks, in a deterministic order."""

    def __init__(self, *args, num_samples: int, **kw):
        super().__init__(*args, **kw)
        self.num_samples = num_samples  # samples this rank will see


def _resolve_workers(num_workers: Optional[int], cfg: ReaderConfig) -> int:
    return cfg.num_workers if num_workers is None else int(num_workers)


def _with_expected(src, expected: dict[str, int]):
    for item in src:
        yield dict(item, expected=expected.get(item["url"]))


@dataclass(frozen=True)
class StreamShape:
    """How an endless training stream is cut: ``batch_size`` per rank, ``steps_per_epoch``
    batches an epoch on every rank, the shuffle ``seed``, the rank split (None: discovered, see
    the module docstring) and the DataLoader workers (None: ``reader_cfg.num_workers``)."""

    batch_size: int
    steps_per_epoch: int
    seed: int = 0
    rank: Optional[int] = None
    world_size: Optional[int] = None
    num_workers: Optional[int] = None


@dataclass(frozen=True)
class _Reading:
    kind: str  # the manifest kind read
    decode: Callable  # a sample -> tensors
    collate: Callable  # samples -> a batch
    output: Callable  # what the loader yields of a batch


def _train_pipeline(urls: list[str], expected: dict[str, int], state: _State, reading: _Reading,
                    shape: StreamShape, num_workers: int):
    seed, rank, world_size = shape.seed, shape.rank, shape.world_size
    resolved_rank, _ = _resolve_rank(rank, world_size)
    resampler = wds.ResampledShards(
        urls, seed=seed, deterministic=True, worker_seed=functools.partial(_worker_seed, resolved_rank)
    )
    if rank is None:
        nodesplitter = wds.split_by_node
    else:
        nodesplitter = functools.partial(_split_by_rank, rank=rank, world_size=world_size)

    pipeline = wds.DataPipeline(
        resampler,
        nodesplitter,
        wds.split_by_worker,
        functools.partial(_with_expected, expected=expected),
        functools.partial(_expand_stage, state=state),
        # shuffle raw (encoded) samples: a buffer of PNG bytes, not of float tensors
        functools.partial(
            _seeded_shuffle, bufsize=state.cfg.shuffle_buffer, seed=seed, rank=resolved_rank, state=state
        ),
        functools.partial(_decode_stage, state=state, decode=reading.decode),
        functools.partial(_batch_stage, state=state, batch_size=shape.batch_size, collate=reading.collate,
                          partial=False),
    )
    per_worker = math.ceil(shape.steps_per_epoch / max(1, num_workers))
    pipeline = pipeline.with_epoch(per_worker)
    return pipeline, resampler


def train_loader(dataset_url: str, split: str, domain: Optional[str], shape: StreamShape,
                 reader_cfg: Optional[ReaderConfig] = None) -> TrainLoader:
    """Endless, resampled, shuffled window batches; exactly ``shape.steps_per_epoch`` per epoch
    on every rank (see the module docstring for rank discovery)."""
    cfg = reader_cfg or ReaderConfig()
    reading = _Reading("windows", functools.partial(decode_window, cfg=cfg), collate_windows, _identity)
    return _train_loader(dataset_url, split, domain, reading, shape, cfg)


def prior_train_loader(prior_url: str, shape: StreamShape, num_frames: Optional[int] = None,
                       reader_cfg: Optional[ReaderConfig] = None, split: Optional[str] = None,
                       domain: Optional[str] = None) -> TrainLoader:
    """Endless batches of teacher priors, ``B x T x 1 x H x W`` float32 (T = num_frames,
    a centred sub-window of the stored frames; None = all stored frames)."""
    cfg = reader_cfg or ReaderConfig()
    reading = _Reading("priors", functools.partial(decode_prior, cfg=cfg, num_frames=num_frames),
                       collate_priors, _prior_output)
    return _train_loader(prior_url, split, domain, reading, shape, cfg)


def _train_loader(dataset_url: str, split: Optional[str], domain: Optional[str], reading: _Reading,
                  shape: StreamShape, cfg: ReaderConfig) -> TrainLoader:
    """The endless, rank-balanced loader shared by windows and priors: ``reading`` says which
    manifest kind it reads, how samples become a batch and what the loader yields of it."""
    if shape.batch_size < 1 or shape.steps_per_epoch < 1:
        raise ValueError("batch_size and steps_per_epoch must be >= 1")
    manifest = read_manifest(dataset_url)
    if manifest.kind != reading.kind:
        raise DatasetError(f"{dataset_url} holds {manifest.kind}, not {reading.kind}")
    selected = select_shards(dataset_url, manifest, split, domain)
    require_samples(selected, dataset_url, split, domain)
    nw = _resolve_workers(shape.num_workers, cfg)
    state = _State(cfg)
    pipeline, resampler = _train_pipeline([u for u, _ in selected], {u: s.num_samples for u, s in selected},
                                          state, reading, shape, nw)
    return TrainLoader(pipeline, state, nw, reading.output, shape.steps_per_epoch, resampler)


def _identity(batch):
    return batch


def _prior_output(batch):
    return batch["prior"]


# ---------------------------------------------------------------------------------------
# evaluation


def eval_segments(
    selected: list[tuple[str, ShardInfo]], rank: int, world_size: int
) -> list[dict[str, Any]]:
    """The shard segments rank ``rank`` reads: contiguous global range
    ``[rank*N//W, (rank+1)*N//W)`` of the samples in manifest order."""
    total = sum(s.num_samples for _, s in selected)
    lo, hi = rank * total // world_size, (rank + 1) * total // world_size
    segments = []
    offset = 0
    for url, s in selected:
        a, b = offset, offset + s.num_samples
        offset = b
        start, end = max(a, lo), min(b, hi)
        if start >= end:
            continue
        seg: dict[str, Any] = {"url": url, "start": start - a, "end": end - a}
        if start == a and end == b:
            seg = {"url": url, "expected": s.num_samples}
        segments.append(seg)
    return segments


class _ListSource(IterableDataset):
    def __init__(self, items: list[dict[str, Any]]):
        self.items = items

    def __iter__(self):
        for item in self.items:
            yield dict(item)


def eval_loader(
    dataset_url: str,
    split: str,
    rank: int = 0,
    world_size: int = 1,
    batch_size: int = 1,
    num_workers: int = 0,
    domain: Optional[str] = None,
    reader_cfg: Optional[ReaderConfig] = None,
) -> EvalLoader:
    """Window batches of a split (all domains unless given), every sample exactly once
    across ranks, in manifest order within each DataLoader worker. The last batch of each
    worker may be short. ``loader.num_samples`` is how many samples this rank gets."""
    cfg = reader_cfg or ReaderConfig()
    if not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} is outside world_size {world_size}")
    manifest = read_manifest(dataset_url)
    selected = select_shards(dataset_url, manifest, split, domain)
    require_samples(selected, dataset_url, split, domain)
    segments = eval_segments(selected, rank, world_size)
    count = sum(
        (seg["end"] - seg["start"]) if "end" in seg else seg["expected"] for seg in segments
    )
    state = _State(cfg)
    pipeline = wds.DataPipeline(
        _ListSource(segments),
        wds.split_by_worker,
        functools.partial(_expand_stage, state=state),
        functools.partial(_decode_stage, state=state, decode=functools.partial(decode_window, cfg=cfg)),
        functools.partial(_batch_stage, state=state, batch_size=batch_size, collate=collate_windows, partial=True),
    )
    return EvalLoader(pipeline, state, int(num_workers), _identity, None, None, num_samples=count)


def iter_samples(
    dataset_url: str,
    split: Optional[str] = None,
    domain: Optional[str] = None,
    decode: bool = False,
    reader_cfg: Optional[ReaderConfig] = None,
) -> Iterator[dict[str, Any]]:
    """Every manifest-listed sample in manifest order, in this process: raw (bytes) or,
    with ``decode=True``, decoded windows/priors. Errors follow ``reader_cfg.on_error``."""
    cfg = reader_cfg or ReaderConfig()
    manifest = read_manifest(dataset_url)
    selected = select_shards(dataset_url, manifest, split, domain)
    state = _State(cfg)
    src = ({"url": u, "expected": s.num_samples} for u, s in selected)
    stream = _expand_stage(src, state)
    if decode:
        fn = (
            functools.partial(decode_window, cfg=cfg)
            if manifest.kind == "windows"
            else functools.partial(decode_prior, cfg=cfg, num_frames=None)
        )
        stream = _decode_stage(stream, state, fn)
    yield from stream
