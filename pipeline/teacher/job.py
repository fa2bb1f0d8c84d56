"""The teacher job: a frozen day model writes its prior depth sequences into new shards.

Engine: Ray Data. The input is the list of the source dataset's day shards; ``map_batches``
runs an actor pool (each actor holds the teacher on GPU or CPU) that reads one whole input
shard, predicts depth for every frame of every window in batches, and writes one output shard
of the same name. Ray Data's own webdataset reader/writer would re-chunk samples across
blocks and name files by block, so one shard out per shard in (and the manifest) could not be
kept; the actor therefore writes its shard itself (the issue allows exactly this).

Safety: each output shard is written atomically, with a sidecar ``<shard>.info.json`` naming
the teacher and source hashes. A re-run skips shards whose sidecar matches and whose bytes
re-hash to it, and redoes the rest. ``manifest.json`` is written last.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from dasp.inference import DepthPredictor
from pipeline import storage
from pipeline.checkpoint import depth_model_files, depth_model_sha256, fetched
from pipeline.cluster import runtime
from pipeline.shards.decode import decode_window, iter_tar_samples
from pipeline.shards.manifest import manifest_sha256, manifest_url, read_manifest
from pipeline.shards.reader_config import ReaderConfig
from pipeline.shards.samples import prior_sample
from pipeline.shards.schema import ShardInfo
from pipeline.shards.writer import DatasetCommit, write_shard
from pipeline.teacher.config import TeacherConfig
from pipeline.viz import colorize_depth, contact_sheet

SIDECAR = ".info.json"


def load_teacher(checkpoint: str, device=None):
    """A DepthPredictor; a wrong architecture raises naming the missing/unexpected keys."""
    files = depth_model_files(checkpoint)
    if files[0].name == "encoder.pth":
        return DepthPredictor.from_monodepth2(str(files[0].parent), device=device)
    return DepthPredictor.from_checkpoint(str(files[0]), device=device)


def predict_window_priors(predictor, frames: torch.Tensor) -> np.ndarray:
    """frames N x F x 3 x H x W -> teacher depth N x F x H x W (float16) at the stored size."""
    n, f = frames.shape[:2]
    depth, _ = predictor(frames.flatten(0, 1))
    return depth[:, 0].unflatten(0, (n, f)).cpu().numpy().astype(np.float16)


class PriorShardActor:
    """Ray Data actor: one input shard in, one prior shard out."""

    def __init__(self, cfg: dict, teacher_hash: str):
        self.cfg = TeacherConfig.model_validate(cfg)
        self.teacher_hash = teacher_hash
        torch.set_num_threads(self.cfg.torch_threads)
        device = "cuda" if self.cfg.num_gpus_per_actor > 0 and torch.cuda.is_available() else "cpu"
        with fetched(self.cfg.checkpoint, tracking_uri=self.cfg.tracking.tracking_uri) as local:
            self.predictor = load_teacher(local, device=device)

    def __call__(self, batch: dict) -> dict:
        rows = [shard_row(self.cfg, self.predictor, str(name), int(expected), str(source_sha), self.teacher_hash)
                for name, expected, source_sha in zip(batch["name"], batch["num_samples"], batch["source_sha256"],
                                                      strict=False)]
        return {k: np.asarray([row[k] for row in rows]) for k in rows[0]}


def shard_row(cfg: TeacherConfig, predictor, name: str, expected: int, source_sha: str, teacher_hash: str) -> dict:
    """One output shard written (:func:`process_shard`), as the row an executor returns: its
    ShardInfo fields, the frames predicted and the seconds it took."""
    t0 = time.perf_counter()
    info, frames = process_shard(cfg, predictor, name, expected, source_sha, teacher_hash)
    return {**info.model_dump(), "frames": frames, "seconds": time.perf_counter() - t0}


def process_shard(cfg: TeacherConfig, predictor, name: str, expected: int, source_sha: str,
                  teacher_hash: str) -> tuple[ShardInfo, int]:
    """Read one source shard, predict priors in batches, write the output shard + sidecar."""
    src_url = storage.join(cfg.windows_url, name)
    out_url = storage.join(cfg.out_url, name)
    reader_cfg = ReaderConfig()
    frames_done = 0

    def samples():
        nonlocal frames_done
        pending = []

        def flush():
            nonlocal frames_done
            stack = torch.stack([d["frames"] for d in pending])
            priors = predict_window_priors(predictor, stack)
            frames_done += priors.shape[0] * priors.shape[1]
            for d, prior in zip(pending, priors, strict=False):
                yield prior_sample(key=d["key"], teacher_sha256=teacher_hash, source_shard=name,
                                   frame_ids=d["meta"]["frame_ids"], prior=prior)
            pending.clear()

        per_batch = max(1, cfg.batch_size // 3)
        for raw in iter_tar_samples(src_url, expected=expected):
            pending.append(decode_window(raw, reader_cfg))
            if len(pending) >= per_batch:
                yield from flush()
        if pending:
            yield from flush()

    info = write_shard(out_url, samples(), kind="priors")
    sidecar = {"shard": info.model_dump(), "teacher_sha256": teacher_hash, "source_sha256": source_sha}
    storage.atomic_write_bytes(out_url + SIDECAR, json.dumps(sidecar, indent=2).encode())
    return info, frames_done


@dataclass(frozen=True)
class _Work:
    """What a teacher run did: ``busy`` is the actors' summed busy time, ``parallel`` how many ran at once."""

    frames: int = 0
    seconds: float = 0.0
    busy: float = 0.0
    parallel: int = 1
    on_ray: bool = False
    written: int = 0
    skipped: int = 0


def _summary(cfg: TeacherConfig, teacher_hash: str, source_hash: str, work: _Work) -> dict:
    """What ``run_teacher`` returns and logs, the same fields whether it wrote shards or not."""
    frames, seconds, busy, parallel = work.frames, work.seconds, work.busy, work.parallel
    return {"frames": frames, "seconds": seconds, "frames_per_s": frames / seconds if seconds else 0.0,
            # throughput once the model is loaded: frames over the busy time per actor (one, in-process)
            "frames_per_s_steady": frames / (busy / parallel) if busy else 0.0,
            # Ray's share: the job's time less the actors' busy time (none in-process)
            "startup_s": max(0.0, seconds - busy / parallel) if work.on_ray and busy else 0.0,
            "shards_written": work.written, "shards_skipped": work.skipped,
            "teacher_sha256": teacher_hash, "source_manifest_sha256": source_hash, "out_url": cfg.out_url}


def _verified(cfg: TeacherConfig, name: str, teacher_hash: str, source_sha: str) -> ShardInfo | None:
    """The ShardInfo of a complete output shard made from the same teacher and source, else None."""
    out_url = storage.join(cfg.out_url, name)
    if not (storage.exists(out_url) and storage.exists(out_url + SIDECAR)):
        return None
    try:
        side = json.loads(storage.read_bytes(out_url + SIDECAR))
    except (OSError, ValueError):
        return None
    if side.get("teacher_sha256") != teacher_hash or side.get("source_sha256") != source_sha:
        return None
    info = ShardInfo.model_validate(side["shard"])
    if hashlib.sha256(storage.read_bytes(out_url)).hexdigest() != info.sha256:
        return None
    return info


def run_teacher(cfg: TeacherConfig, ray_address: str | None = None, executor=None) -> dict:
    """Make (or complete) the prior dataset. Returns a summary dict.

    ``executor(cfg, todo, teacher_hash, ray_address) -> rows`` writes the missing prior shards;
    the default follows ``cfg.executor``: the Ray Data actor pool (:func:`run_actors`) or a loop
    in this process (:func:`run_in_process`), with the same shards, sidecars, manifest and checks."""
    cfg = cfg.resolved()
    # Everything that can be wrong is checked before any work starts.
    with fetched(cfg.checkpoint, tracking_uri=cfg.tracking.tracking_uri) as local_checkpoint:
        load_teacher(local_checkpoint, device="cpu")  # a bad file is named here, in one line
        teacher_hash = depth_model_sha256(local_checkpoint)
    source = read_manifest(cfg.windows_url)
    source_hash = manifest_sha256(cfg.windows_url)
    shards = source.select(cfg.split, cfg.domain)
    if not shards:
        raise ValueError(f"{cfg.windows_url} has no {cfg.split}/{cfg.domain} shards for the teacher")
    manifest_config = {"teacher_checkpoint": cfg.checkpoint, "teacher_sha256": teacher_hash,
                       "source_url": cfg.windows_url, "source_manifest_sha256": source_hash,
                       "split": cfg.split, "domain": cfg.domain}
    if storage.exists(manifest_url(cfg.out_url)):
        existing = read_manifest(cfg.out_url)
        if (existing.config.get("teacher_sha256") == teacher_hash
                and existing.config.get("source_manifest_sha256") == source_hash):
            print(f"[teacher] {cfg.out_url} is complete for this teacher and source; nothing to do")
            return _summary(cfg, teacher_hash, source_hash, _Work(skipped=len(existing.shards)))
        if not cfg.overwrite:
            raise FileExistsError(f"{cfg.out_url} holds priors of another teacher or source; set overwrite=true")
    # Shards of a killed run are kept when their sidecar matches (resume); the manifest is not.
    commit = DatasetCommit(cfg.out_url, "priors", overwrite=True)
    for orphan in commit.removed_temporaries:
        print(f"[teacher] removed {orphan}, left by an interrupted run")

    done: dict[str, ShardInfo] = {}
    todo = []
    for s in shards:
        info = _verified(cfg, s.name, teacher_hash, s.sha256)
        if info is not None:
            done[s.name] = info
        else:
            todo.append(s)
    print(f"[teacher] {len(shards)} input shards: {len(done)} already complete, {len(todo)} to write")
    t0 = time.perf_counter()
    frames, busy = 0, 0.0
    if todo:
        executor = executor or {"ray": run_actors, "local": run_in_process}[cfg.executor]
        rows = executor(cfg, todo, teacher_hash, ray_address)
        for row in rows:
            done[row["name"]] = ShardInfo(**{k: row[k] for k in ShardInfo.model_fields})
            frames += int(row["frames"])
            busy += float(row["seconds"])
    seconds = time.perf_counter() - t0
    commit.commit([done[s.name] for s in shards], manifest_config)
    on_ray = executor is run_actors
    work = _Work(frames, seconds, busy, min(cfg.concurrency, max(len(todo), 1)) if on_ray else 1, on_ray,
                 written=len(todo), skipped=len(shards) - len(todo))
    summary = _summary(cfg, teacher_hash, source_hash, work)
    print(f"[teacher] wrote {len(todo)} shards, {frames} frames in {seconds:.1f}s "
          f"({summary['frames_per_s']:.1f} frames/s with start-up, {summary['frames_per_s_steady']:.1f} "
          f"in the actors); manifest at {cfg.out_url}/manifest.json")
    if cfg.tracking.enabled:
        _log(cfg, summary)
    return summary


def run_actors(cfg: TeacherConfig, todo: list[ShardInfo], teacher_hash: str, ray_address: str | None) -> list[dict]:
    import ray

    # On a Ray of its own (one machine), a lost actor is not restarted: a restart there repeats
    # what killed it (memory), and Ray Data's default (restart forever) makes Ray's core worker
    # print a 420-character error line on every run (ray-project/ray#53727). The job then fails,
    # and a rerun writes only the missing shards. On a cluster, Ray Data's default stays.
    started = runtime.start_ray(ray_address)
    restarts = {"max_restarts": 0} if runtime.on_a_local_ray() else {}
    try:
        items = [{"name": s.name, "num_samples": s.num_samples, "source_sha256": s.sha256} for s in todo]
        ds = ray.data.from_items(items, override_num_blocks=len(items))
        with warnings.catch_warnings():  # Ray 2.61 (pinned) has no named parameter for max_restarts yet
            warnings.filterwarnings("ignore", message="`ray_remote_args` is deprecated")
            ds = ds.map_batches(
                PriorShardActor,
                fn_constructor_kwargs={"cfg": cfg.model_dump(), "teacher_hash": teacher_hash},
                batch_size=1,
                compute=ray.data.ActorPoolStrategy(size=min(cfg.concurrency, len(items))),  # `concurrency=` is deprecated
                num_gpus=cfg.num_gpus_per_actor or None,
                num_cpus=cfg.num_cpus_per_actor,
                **restarts,
            )
        return [{k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()} for row in ds.take_all()]
    finally:
        # A Ray this job started is shut down by it. Left to the interpreter's exit, a Ray Data
        # actor outlived `dasp teacher` by over 30 s, burning CPU; with this shutdown one was
        # still there 10 s after the exit, and gone a minute later (2026-12-18).
        if started:
            ray.shutdown()


def run_in_process(cfg: TeacherConfig, todo: list[ShardInfo], teacher_hash: str, _address=None) -> list[dict]:
    """The rows :func:`run_actors` returns, from a loop in this process (``executor: local``)."""
    torch.set_num_threads(cfg.torch_threads)
    with fetched(cfg.checkpoint, tracking_uri=cfg.tracking.tracking_uri) as local:
        predictor = load_teacher(local, device="cpu")
    return [shard_row(cfg, predictor, s.name, s.num_samples, s.sha256, teacher_hash) for s in todo]


def _log(cfg: TeacherConfig, summary: dict) -> None:
    # Imported here: the Ray Data actors import this module, and need no MLflow.
    from pipeline import tracking

    spec = tracking.RunSpec(
        "teacher", f"teacher/{cfg.out_url}/{summary['teacher_sha256']}",
        params={k: v for k, v in cfg.model_dump().items() if k != "tracking"},
        tags={"stage": "teacher", "teacher_sha256": summary["teacher_sha256"]}, resume=False,
        datasets=[(cfg.windows_url, "source"), (cfg.out_url, "priors")],
        description=f"Teacher priors: {cfg.checkpoint} on the {cfg.split}/{cfg.domain} windows of "
                    f"{cfg.windows_url} -> {cfg.out_url}; {summary['frames']} frames in "
                    f"{summary['shards_written']} new shards.")
    with tracking.run(cfg.tracking.tracking_uri, cfg.tracking.experiment, spec,
                      artifact_location=cfg.tracking.artifact_location) as logger:
        logger.metrics({"teacher/frames": summary["frames"], "teacher/frames_per_s": summary.get("frames_per_s", 0.0),
                        "teacher/shards_written": summary["shards_written"]}, step=0)
        sheet = contact_sheet_of_priors(cfg, cfg.sheet_samples)
        if sheet is not None:
            logger.image(sheet, "priors/contact_sheet.png")
        logger.text(json.dumps(summary, indent=2), "priors/summary.json")


def contact_sheet_of_priors(cfg: TeacherConfig, n: int):
    """Day frames next to their colourised priors, for the first ``n`` windows."""
    if n <= 0:
        return None

    manifest = read_manifest(cfg.out_url)
    first = manifest.shards[0]
    src = {d["__key__"]: d for d in _take(storage.join(cfg.windows_url, first.name), n)}
    rows = []
    for raw in _take(storage.join(cfg.out_url, first.name), n):
        window = decode_window(src[raw["__key__"]], ReaderConfig())
        prior = np.load(__import__("io").BytesIO(raw["prior.npy"])).astype(np.float32)
        row = []
        for f in range(prior.shape[0]):
            row.append((window["frames"][f].permute(1, 2, 0).numpy() * 255).astype(np.uint8))
            row.append(colorize_depth(prior[f] / max(prior[f].mean(), 1e-6) * 10, max_depth=30))
        rows.append(row)
    return contact_sheet(rows)


def _take(url: str, n: int) -> list[dict]:
    out = []
    for raw in iter_tar_samples(url):
        out.append(raw)
        if len(out) >= n:
            break
    return out


