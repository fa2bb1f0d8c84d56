"""Reading ``torch.save`` files with ``weights_only=True`` and errors that name the file.

A checkpoint that is missing, empty, truncated (a crash while writing) or not a torch file
at all is a :class:`CheckpointError` in one line, which the ``dasp`` CLI prints with exit
status 2, instead of ``torch.load``'s ``EOFError`` or ``UnpicklingError`` traceback.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn


class CheckpointError(ValueError):
    """A checkpoint (or Monodepth2 file) that cannot be used; the message names it."""


def load_torch_file(path: str | Path, expected: str, map_location="cpu"):
    """``torch.load(path, weights_only=True)``; ``expected`` says what the file should be, for
    the error (e.g. "a dasp-checkpoint-v1 file written by dasp train")."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: no such file (expected {expected})")
    if p.stat().st_size == 0:
        raise CheckpointError(f"{p}: the file is empty (expected {expected})")
    try:
        return torch.load(p, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 - EOFError, UnpicklingError, RuntimeError (zip), ...
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise CheckpointError(
            f"{p}: truncated or not a torch checkpoint ({type(err).__name__}: {reason}); expected {expected}"
        ) from None


def check_state_dict(module: nn.Module, state_dict: dict, source_name: str) -> None:
    """Raise CheckpointError listing the missing, unexpected and wrong-shape keys of ``state_dict``.

    A missing BatchNorm ``num_batches_tracked`` is accepted: files saved before that buffer
    existed lack it, and ``load_state_dict`` fills it in.
    """
    expected = module.state_dict()
    missing = [k for k in expected if k not in state_dict and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state_dict if k not in expected]
    wrong_shape = [
        f"{k}: file {tuple(v.shape)} vs model {tuple(expected[k].shape)}"
        for k, v in state_dict.items()
        if k in expected and torch.is_tensor(v) and v.shape != expected[k].shape
    ]
    if missing or unexpected or wrong_shape:
        parts = []
        if missing:
            parts.append(f"missing keys {missing}")
        if unexpected:
            parts.append(f"unexpected keys {unexpected}")
        if wrong_shape:
            parts.append(f"wrong shapes {wrong_shape}")
        raise CheckpointError(
            f"{source_name} does not match {type(module).__name__}: " + "; ".join(parts)
        )
