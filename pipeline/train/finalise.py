"""A finished run's final checkpoint: fetched to a local file, logged to its MLflow run with
a summary, and packaged as an MLflow model of the depth net."""

from __future__ import annotations

import json
import tempfile
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pyarrow.fs as pafs
import torch

from dasp.config import MethodConfig
from dasp.inference import DepthPredictor
from pipeline import checkpoint as ckpt_io
from pipeline import storage, tracking
from pipeline.config import VAL_METRIC, JobConfig


def finalise(job: JobConfig, logger, final) -> str | None:
    """The final checkpoint as a local file (copied from remote storage), logged to ``logger``'s run
    with its summary and, with ``tracking.log_model``, as an MLflow model.

    ``final``: ``(path, pyarrow filesystem or None)`` of the final checkpoint's folder, or None."""
    if final is None:
        return None
    path, fs = final

    if fs is None or isinstance(fs, pafs.LocalFileSystem):
        local_file = Path(path) / ckpt_io.FILENAME
    else:  # the caller gets a local file: the copy is theirs to keep or remove
        local_dir = Path(tempfile.mkdtemp(prefix="dasp-final-"))
        pafs.copy_files(f"{path}/{ckpt_io.FILENAME}", str(local_dir / ckpt_io.FILENAME),
                        source_filesystem=fs, destination_filesystem=pafs.LocalFileSystem(),
                        chunk_size=storage.COPY_CHUNK_SIZE)
        local_file = local_dir / ckpt_io.FILENAME
    run_id = logger.run_id
    if run_id and job.tracking.enabled:
        state = ckpt_io.load(local_file)
        if job.tracking.log_checkpoints:
            # MLflow's copy is for scoring and sharing; a run resumes from its own storage, so
            # the optimisers' state (over half the bytes with Adam) is left out here.
            with tempfile.TemporaryDirectory(prefix="dasp-final-") as tmp:
                torch.save(ckpt_io.without_resume_state(state), Path(tmp) / ckpt_io.FILENAME)
                logger.artifact(str(Path(tmp) / ckpt_io.FILENAME), "checkpoints/final")
        summary = {"step": state["step"], "best_" + VAL_METRIC: state["extra"].get("best")}
        logger.text(json.dumps(summary, indent=2), "checkpoints/final/summary.json")
        if job.tracking.log_model:
            log_depth_model(job, run_id, state)
    return str(local_file)


# What MLflow 3.18's requirement inference finds for the logged depth model (a pt2 graph),
# listed so that logging skips that inference: it loads the model in a subprocess, 9.4-10.5 s
# per model against 1.2-1.3 s with the list (64x96, this 2-core CPU, 2026-12-15).
MODEL_REQUIREMENTS = ("mlflow", "cloudpickle", "numpy", "pandas", "torch", "tqdm")


def model_requirements() -> list[str]:
    """MODEL_REQUIREMENTS pinned to the versions installed here (local labels such as +cu dropped)."""
    return [f"{name}=={version(name).split('+')[0]}" for name in MODEL_REQUIREMENTS]


def log_depth_model(job: JobConfig, run_id: str, state: dict) -> None:
    """The depth net as an MLflow pytorch model of the run (signature, input example, the slim
    checkpoint as an extra file), registered as ``tracking.registered_model`` when set."""
    method = MethodConfig.model_validate(state["method_config"])
    predictor = DepthPredictor.from_state(state, device="cpu")
    # Two images: MLflow exports the module with torch.export, which fixes a batch dimension of
    # size 1 (`mlflow models serve` then refused 2 images: "Guard failed: images.size()[0] == 1").
    example = np.random.default_rng(0).random(
        (2, 3, method.model.height, method.model.width), dtype=np.float32)
    with torch.no_grad():
        output = predictor.as_module()(torch.from_numpy(example)).numpy()
    # The depth net alone (no optimiser, pose net or D), for DepthPredictor.load: what a
    # models:/ URI resolves to wherever a checkpoint is accepted (pipeline.checkpoint.fetch).
    with tempfile.TemporaryDirectory(prefix="dasp-model-") as tmp:
        slim = Path(tmp) / ckpt_io.FILENAME
        torch.save({k: state[k] for k in ("format", "step", "stage", "method_config", "depth_net")}, slim)
        tracking.log_pytorch_model(job.tracking.tracking_uri, run_id, predictor.as_module(), example, output,
                                   [str(slim)], job.tracking.registered_model, model_requirements())
