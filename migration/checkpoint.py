"""Checkpoints and the on-disk replay buffer: written atomically, read without running code.

A checkpoint is a ``torch.save`` of plain containers of tensors and numbers, loaded back with
``torch.load(weights_only=True)``, which refuses any pickled object that is not one of those.
The replay buffer is kept as TensorDict memory maps (raw arrays plus JSON metadata): no pickle.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from migration.atomic import save_torch_atomic

CHECKPOINT_FORMAT = "migration-checkpoint-v1"


class CheckpointError(ValueError):
    """A file that is not one of our checkpoints, or one from another configuration."""


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    save_torch_atomic(path, {"format": CHECKPOINT_FORMAT, **payload})


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load one of our checkpoints without executing code (``weights_only=True``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # an unpickling refusal or a damaged file: not ours to trust
        reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else ""
        raise CheckpointError(
            f"{path} is not a migration checkpoint ({type(error).__name__}: {reason})"
        ) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a migration checkpoint (format {CHECKPOINT_FORMAT})")
    return data


def save_buffer(buffer: TensorDictReplayBuffer, directory: Path) -> dict[str, Any]:
    """Write the buffer's transitions under ``directory`` (via a temporary folder and a rename).

    Returns what :func:`load_buffer` needs besides the folder: its size and the writer's state.
    """
    size = len(buffer)
    tmp = directory.with_name(directory.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    if size:
        buffer.storage[:size].memmap(prefix=tmp)
    else:
        tmp.mkdir(parents=True)
    shutil.rmtree(directory, ignore_errors=True)
    tmp.rename(directory)
    return {"size": size, "writer": dict(buffer.writer.state_dict())}


def load_buffer(buffer: TensorDictReplayBuffer, directory: Path, saved: dict[str, Any]) -> None:
    """Refill an empty buffer with what :func:`save_buffer` wrote, in the same slots."""
    if saved["size"]:
        if not (directory / "meta.json").is_file():
            raise FileNotFoundError(f"the replay buffer of this checkpoint is missing: {directory}")
        data = TensorDict.load_memmap(directory)
        if data.shape[0] != saved["size"]:
            raise CheckpointError(f"{directory} holds {data.shape[0]} transitions, not {saved}")
        buffer.extend(data.clone())
    buffer.writer.load_state_dict(saved["writer"])


def prune(directory: Path, pattern: str, keep: str) -> None:
    """Remove the folders matching ``pattern`` in ``directory`` except ``keep``."""
    for path in directory.glob(pattern):
        if path.name != keep and path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
