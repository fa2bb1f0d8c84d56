"""Training checkpoints: everything needed to continue a run exactly where it stopped.

One file, ``checkpoint.pt``, in a Ray checkpoint directory. It holds the nets, both
optimisers, the schedulers, the adversarial game's state (guard, fake pool: rank 0's), the
step, the configs and rank 0's RNG states. It loads with
``torch.load(weights_only=True)``, so it holds only tensors and plain containers.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import random
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dasp.inference import CHECKPOINT_FORMAT as FORMAT
from dasp.step import unwrap
from dasp.torch_file import CheckpointError, load_torch_file
from pipeline import storage

FILENAME = "checkpoint.pt"


def rng_state() -> dict:
    """The process's torch, numpy, Python (and CUDA) random states, as a checkpoint holds them."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "cached": float(np_state[4])},
        "python": list(random.getstate()[1]),
        "python_version": random.getstate()[0],
        "python_gauss": random.getstate()[2],  # random.gauss's cached second value
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore :func:`rng_state`'s states (a checkpoint written before ``python_gauss``: None)."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    random.setstate((state["python_version"], tuple(state["python"]), state.get("python_gauss")))
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])  # on other GPUs than it was saved on, their own stays


def rank_state(game=None) -> dict:
    """What differs between ranks and is not a weight: the RNG and the game (its fake pool)."""
    return {"rng": rng_state(), "game": game.state_dict() if game is not None else None}


def restore_rank_state(state: dict, rank: int, world: int, game=None) -> bool:
    """Rank ``rank``'s own state from a checkpoint written by ``world`` ranks; False (nothing
    restored) when it was written by another number of ranks or before ranks were saved."""
    ranks = state.get("ranks")
    if not ranks or len(ranks) != world:
        return False
    set_rng_state(ranks[rank]["rng"])
    if game is not None and ranks[rank].get("game") is not None:
        game.load_state_dict(ranks[rank]["game"])
    return True


@dataclass
class Parts:
    """What a checkpoint holds of a run: the nets, and for a resume their optimisers, schedules
    and the game. With an ``ema`` (:func:`dasp.step.build_ema`), the file's ``depth_net`` is the
    averaged weights, which every reader of a checkpoint predicts with, and ``depth_net_train``
    the trained ones."""

    depth_net: Any
    pose_net: Any
    discriminator: Any = None
    opt_g: Any = None
    opt_d: Any = None
    scheduler: Any = None
    scheduler_d: Any = None
    game: Any = None
    ema: Any = None


def _state_dict(part) -> dict | None:
    return part.state_dict() if part is not None else None


def save(directory: str | Path, parts: Parts, *, step: int, job_config: dict, extra: dict | None = None,
         resumable: bool = True, ranks: list[dict] | None = None) -> Path:
    """Write ``checkpoint.pt`` of ``parts`` into ``directory`` (written to a temp name, then renamed).

    ``resumable=False`` writes :func:`without_resume_state` of it (no optimiser, schedule or rank
    state: None in the file), for a checkpoint that is only scored, such as a run's best: a third
    of the bytes with Adam. ``ranks``: every rank's own random state and game
    (:func:`rank_state`), in rank order, so that a resume on as many ranks draws what the
    uninterrupted run would have."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {
        "format": FORMAT,
        "step": step,
        "stage": job_config.get("stage"),
        "method_config": job_config["method"],
        "job_config": job_config,
        "depth_net": (parts.ema.module if parts.ema is not None else unwrap(parts.depth_net)).state_dict(),
        "depth_net_train": unwrap(parts.depth_net).state_dict() if parts.ema is not None else None,
        "ema_n_averaged": int(parts.ema.n_averaged) if parts.ema is not None else None,
        "pose_net": unwrap(parts.pose_net).state_dict(),
        "discriminator": _state_dict(unwrap(parts.discriminator)),
        "opt_g": _state_dict(parts.opt_g),
        "opt_d": _state_dict(parts.opt_d),
        "scheduler": _state_dict(parts.scheduler),
        "scheduler_d": _state_dict(parts.scheduler_d),
        "game": _state_dict(parts.game),
        "rng": rng_state(),
        "ranks": ranks,
        "extra": extra or {},
    }
    if not resumable:
        state = without_resume_state(state)
    tmp = directory / (FILENAME + ".partial")
    torch.save(state, tmp)
    tmp.replace(directory / FILENAME)
    return directory / FILENAME


RESUME_ONLY = ("opt_g", "opt_d", "scheduler", "scheduler_d", "ranks")  # what a scoring copy leaves out


def without_resume_state(state: dict) -> dict:
    """A loaded checkpoint for scoring: the nets and the game, without the optimisers' and
    schedules' state and the ranks' random states (a third of the bytes with Adam)."""
    return {**state, **dict.fromkeys(RESUME_ONLY)}


def load(path: str | Path, map_location="cpu") -> dict:
    """Load a checkpoint file, or the ``checkpoint.pt`` inside a directory."""
    path = Path(path)
    if path.is_dir():
        path = path / FILENAME
    state = load_torch_file(path, f"a {FORMAT} file written by dasp train", map_location=map_location)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint (format: {found!r})")
    return state


def load_latest(candidates: Iterable[str]) -> tuple[dict, str] | tuple[None, None]:
    """The newest checkpoint of ``candidates`` (newest first) that loads, and its path. One
    that does not (truncated by a crash while writing, say) is reported and skipped; when
    there were checkpoints but none loads, the run stops rather than start again from zero."""
    skipped = []
    try:
        for path in candidates:
            try:
                return load(path), path
            except CheckpointError as err:
                skipped.append(str(err))
                print(f"WARNING: checkpoint unusable, falling back to the previous one: {err}", flush=True)
    finally:
        if hasattr(candidates, "close"):  # a generator's downloaded copy goes now
            candidates.close()
    if skipped:
        raise CheckpointError(f"none of the run's {len(skipped)} checkpoints loads: {skipped[-1]}")
    return None, None


def restore(state: dict, parts: Parts, rng: bool = True) -> int:
    """Load ``state`` into ``parts`` (a part that is None, or that the file lacks, is left as
    it is); returns the step to continue from. The trained depth net's weights are
    ``depth_net_train`` where an EMA was kept (see :func:`restore_ema`)."""
    unwrap(parts.depth_net).load_state_dict(state.get("depth_net_train") or state["depth_net"])
    unwrap(parts.pose_net).load_state_dict(state["pose_net"])
    if parts.discriminator is not None and state.get("discriminator") is not None:
        unwrap(parts.discriminator).load_state_dict(state["discriminator"])
    for name in ("opt_g", "opt_d", "scheduler", "scheduler_d", "game"):
        if getattr(parts, name) is not None and state.get(name) is not None:
            getattr(parts, name).load_state_dict(state[name])
    if rng:
        set_rng_state(state["rng"])
    return int(state["step"])


def load_nets(uri: str, depth_net, pose_net, tracking_uri: str | None = None) -> None:
    """Start ``depth_net`` and ``pose_net`` from a checkpoint's trained weights
    (``method.model.init_from``); a checkpoint of other shapes is a CheckpointError naming it."""
    with fetched(uri, tracking_uri=tracking_uri) as local:
        state = load(local)
    try:
        unwrap(depth_net).load_state_dict(state.get("depth_net_train") or state["depth_net"])
        unwrap(pose_net).load_state_dict(state["pose_net"])
    except (KeyError, RuntimeError) as err:
        raise CheckpointError(f"method.model.init_from {uri}: its nets do not fit this model's "
                              f"({type(err).__name__}: {str(err).splitlines()[0][:300]})") from None


def restore_ema(state: dict, ema) -> None:
    """Load the averaged weights of ``state`` into ``ema``; a checkpoint written without an EMA
    starts the average at its weights."""
    ema.module.load_state_dict(state["depth_net"])
    ema.n_averaged.fill_(state.get("ema_n_averaged") or 1)


MLFLOW_MODEL_SCHEMES = ("models:/", "runs:/")  # a logged model (dasp train logs it with its checkpoint.pt)


def is_remote(uri: str) -> bool:
    """Whether :func:`fetch` copies ``uri`` (an object store URL or a registered model)."""
    return "://" in uri or uri.startswith(MLFLOW_MODEL_SCHEMES)


@contextlib.contextmanager
def fetched(uri: str, tracking_uri: str | None = None) -> Iterator[str]:
    """:func:`fetch` for a caller that loads the checkpoint and lets the file go: a remote one
    is copied into a temporary folder removed on exit (a ~400 MB copy a call was otherwise left
    in the temp folder); a local path is yielded as it is."""
    if not is_remote(uri):
        yield uri
        return
    with tempfile.TemporaryDirectory(prefix="dasp-ckpt-") as tmp:
        yield fetch(uri, cache_dir=tmp, tracking_uri=tracking_uri)


def fetch(uri: str, cache_dir: str | Path | None = None, tracking_uri: str | None = None) -> str:
    """A local path for a checkpoint URI: a local path, an s3://... file or folder, or a
    registered model (``models:/NAME/VERSION``, ``models:/NAME@ALIAS``) of ``tracking_uri``
    (default: MLflow's, e.g. $MLFLOW_TRACKING_URI).

    Remote files are copied once into ``cache_dir`` (default: a temp folder): a training
    checkpoint (``checkpoint.pt``, or a folder holding it) or Monodepth2 release files.
    """
    if not is_remote(uri):
        return uri

    target = Path(cache_dir or tempfile.mkdtemp(prefix="dasp-ckpt-"))
    target.mkdir(parents=True, exist_ok=True)
    if uri.startswith(MLFLOW_MODEL_SCHEMES):
        from pipeline import tracking

        try:
            local = tracking.download_model(uri, str(target), tracking_uri)
        except tracking.ModelNotFound as err:
            reason = str(err)
            what = "registered model" if uri.startswith("models:/") else "logged model"
            raise CheckpointError(f"{uri}: cannot resolve the {what} ({reason}); expected models:/NAME/VERSION, "
                                  f"models:/NAME@ALIAS or runs:/RUN_ID/model of {tracking_uri or 'MLflow'}") from None
        found = sorted(local.rglob(FILENAME))
        if not found:
            raise CheckpointError(f"{uri} holds no {FILENAME}: a model registered by dasp train carries one")
        return str(found[0])
    names = [FILENAME, "encoder.pth", "depth.pth", "pose_encoder.pth", "pose.pth"]
    if uri.endswith((".pt", ".pth")):
        local = target / uri.rstrip("/").rsplit("/", 1)[-1]
        try:
            local.write_bytes(storage.read_bytes(uri))
        except FileNotFoundError:
            raise CheckpointError(f"{uri}: no such checkpoint file") from None
        return str(local)
    found = False
    for name in names:
        remote = storage.join(uri, name)
        if storage.exists(remote):
            (target / name).write_bytes(storage.read_bytes(remote))
            found = True
    if not found:
        raise CheckpointError(f"{uri}: no {FILENAME} or Monodepth2 files there")
    return str(target)


def depth_model_files(checkpoint: str) -> list[Path]:
    """The files a depth model is read from: a dasp checkpoint, or a Monodepth2 release's folder."""
    p = Path(checkpoint)
    if p.is_dir():
        if (p / "checkpoint.pt").exists():
            return [p / "checkpoint.pt"]
        files = [p / "encoder.pth", p / "depth.pth"]
        missing = [str(f) for f in files if not f.exists()]
        if missing:
            raise CheckpointError(f"model folder {p} has neither checkpoint.pt nor {missing}")
        return files
    if not p.exists():
        raise CheckpointError(f"{p}: no such file (expected a day-stage checkpoint or a Monodepth2 folder)")
    return [p]


def depth_model_sha256(checkpoint: str) -> str:
    """A depth model's identity (the teacher's, recorded in every prior and in the manifest; a
    predicted depth's): for a dasp
    checkpoint the sha256 of what its predictions depend on, the model config (sizes, depth
    range) and the depth net it predicts with (names, dtypes, shapes and bytes), so that the
    same teacher hashes the same whatever else the file holds (its MLflow run id, optimiser
    state); for a Monodepth2 release, of its weight files."""
    h = hashlib.sha256()
    files = depth_model_files(checkpoint)
    if files[0].name != "encoder.pth":  # a dasp checkpoint, as load_teacher reads it
        state = load(files[0])
        model = (state.get("method_config") or {}).get("model")  # sizes and depth range: the priors' too
        h.update(json.dumps(model, sort_keys=True).encode())
        for name, tensor in sorted(state["depth_net"].items()):
            tensor = tensor.detach().cpu().contiguous()  # view(uint8): any dtype, bf16 too
            h.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)}".encode())
            h.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
        return h.hexdigest()
    for f in files:
        h.update(f.name.encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()
