"""Checkpoints and the on-disk replay buffer: written atomically, read without running code and
verified against what was recorded when they were written. What a checkpoint holds and where it
goes in a run folder is :mod:`migration.persistence`'s.

A checkpoint is a ``torch.save`` of plain containers of tensors and numbers, loaded back with
``torch.load(weights_only=True)``, which refuses any pickled object that is not one of those;
it carries the SHA-256 of its own content (:func:`content_digest`). The replay buffer is kept as
TensorDict memory maps (raw arrays plus JSON metadata, no pickle); ``last.pt`` records the size
and SHA-256 of each of its files. A mismatch is refused with :class:`CheckpointError`, never
repaired. Checkpoints written before these records existed load unverified.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from migration.atomic import write_atomic
from migration.checks import DamagedFileError, one_line

CHECKPOINT_FORMAT = "migration-checkpoint-v1"
DIGEST = "content_sha256"  # a checkpoint's digest of its own content (absent in older ones)


class CheckpointError(DamagedFileError):
    """A file that is not one of our checkpoints, one that does not match what was recorded
    when it was written, or one from another configuration."""


def checkpoint_step(step: str) -> None:
    """Marks the end of each step of a checkpoint's write sequence
    (:meth:`migration.persistence.TrainingState.save`); does nothing. A fault-injection test
    replaces it to kill the process right there."""


# --------------------------------------------------------------------- verified content
def content_digest(obj: Any) -> str:
    """SHA-256 of nested dicts, lists and tuples of tensors and plain values, independent of
    how they were serialised: ``torch.load`` of a saved object gives the same digest."""
    digest = hashlib.sha256()

    def feed(node: Any) -> None:
        if isinstance(node, torch.Tensor):
            node = node.detach().cpu().contiguous()
            digest.update(f"tensor {node.dtype} {tuple(node.shape)};".encode())
            digest.update(node.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(node, dict):
            digest.update(f"dict {len(node)};".encode())
            for key in sorted(node, key=repr):
                feed(key)
                feed(node[key])
        elif isinstance(node, list | tuple):
            digest.update(f"{type(node).__name__} {len(node)};".encode())
            for item in node:
                feed(item)
        else:
            digest.update(f"{type(node).__name__} {node!r};".encode())

    feed(obj)
    return digest.hexdigest()


def file_record(path: Path) -> dict[str, Any]:
    """What :func:`verify_file` checks a file against later: its size and SHA-256."""
    with open(path, "rb") as file:
        sha256 = hashlib.file_digest(file, "sha256").hexdigest()
    return {"size": path.stat().st_size, "sha256": sha256}


def verify_file(path: Path, record: dict[str, Any]) -> None:
    """Refuse ``path`` unless it has the size and SHA-256 of ``record`` (:func:`file_record`)."""
    if not path.is_file():
        raise CheckpointError(f"{path} is missing: the checkpoint recorded it")
    size = path.stat().st_size
    if size != record["size"]:
        raise CheckpointError(f"{path} is damaged: {size} bytes, not the {record['size']} written")
    if file_record(path)["sha256"] != record["sha256"]:
        raise CheckpointError(f"{path} is damaged: its SHA-256 is not the one recorded")


# ------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` with its :func:`content_digest`, atomically: the rename onto ``path``
    is the moment the new checkpoint replaces the old one."""
    content = {"format": CHECKPOINT_FORMAT, **payload}
    content[DIGEST] = content_digest(content)

    def write(file) -> None:
        torch.save(content, file)
        checkpoint_step(f"{Path(path).name} written")  # complete but not yet renamed

    write_atomic(path, write)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load one of our checkpoints without executing code (``weights_only=True``) and check
    its content against the digest written with it (older checkpoints have none)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # an unpickling refusal or a damaged file: not ours to trust
        raise CheckpointError(f"{path} is not a migration checkpoint ({one_line(error)})") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a migration checkpoint (format {CHECKPOINT_FORMAT})")
    digest = data.pop(DIGEST, None)
    if digest is not None and digest != content_digest(data):
        raise CheckpointError(f"{path} is damaged: its content does not match its digest")
    return data


def load_state(target: Any, state: dict[str, Any], path: Path) -> None:
    """``target.load_state_dict(state)``; a state of other sizes or keys is refused by name."""
    try:
        target.load_state_dict(state)
    except (RuntimeError, KeyError, ValueError) as error:
        raise CheckpointError(
            f"{path} does not fit this configuration ({one_line(error)})"
        ) from None


def one_adam_state(optimizers: dict[str, Any]) -> dict[str, Any]:
    """The saved optimizer states by name, those of a checkpoint from before one Adam stepped
    all of SAC's parameters (``"actor"``, ``"qvalue"``, ``"alpha"``, an Adam each) as that one
    Adam's (``"sac"``): the same parameters in the same order, each with its own moments."""
    if set(optimizers) != {"actor", "qvalue", "alpha"}:
        return optimizers
    state, parameters = {}, []
    for name in ("actor", "qvalue", "alpha"):
        for index in optimizers[name]["param_groups"][0]["params"]:
            if index in optimizers[name]["state"]:
                state[len(parameters)] = optimizers[name]["state"][index]
            parameters.append(len(parameters))
    group = {**optimizers["actor"]["param_groups"][0], "params": parameters}
    return {"sac": {"state": state, "param_groups": [group]}}


# ------------------------------------------------------------------------ replay buffer
def save_buffer(buffer: TensorDictReplayBuffer, directory: Path) -> dict[str, Any]:
    """Write the buffer's transitions into ``directory``, a folder that must not exist yet.

    Returns what :func:`load_buffer` needs besides the folder: its size, the writer's state and
    the record (:func:`file_record`) of every file written, by path relative to ``directory``.
    """
    size = len(buffer)
    if size:
        buffer.storage[:size].memmap(prefix=directory)
    else:
        directory.mkdir(parents=True)
    files = {
        path.relative_to(directory).as_posix(): file_record(path)
        for path in sorted(directory.rglob("*"))
        if path.is_file()
    }
    return {
        "size": size,
        "writer": dict(buffer.writer.state_dict()),
        "sampler": dict(buffer.sampler.state_dict()),  # prioritized replay's priorities
        "files": files,
    }


def load_buffer(buffer: TensorDictReplayBuffer, directory: Path, saved: dict[str, Any]) -> None:
    """Refill an empty buffer with what :func:`save_buffer` wrote, in the same slots, after
    checking every file against its record (older checkpoints have none)."""
    for name, record in saved.get("files", {}).items():
        verify_file(directory / name, record)
    if saved["size"]:
        if not (directory / "meta.json").is_file():
            raise CheckpointError(f"the replay buffer of this checkpoint is missing: {directory}")
        sizes = {path: path.stat().st_size for path in directory.rglob("*") if path.is_file()}
        try:
            data = TensorDict.load_memmap(directory)
        except Exception as error:  # damaged metadata or arrays: refuse, never repair
            raise CheckpointError(
                f"{directory} is not a readable replay buffer ({one_line(error)})"
            ) from None
        grown = [path.name for path, size in sizes.items() if path.stat().st_size != size]
        if grown:  # a memory map shorter than its metadata says: the reader zero-filled it
            raise CheckpointError(f"{directory} is damaged: {grown} shorter than their metadata")
        if data.shape[0] != saved["size"]:
            raise CheckpointError(
                f"{directory} holds {data.shape[0]} transitions, not {saved['size']}"
            )
        buffer.extend(data.clone())
    buffer.writer.load_state_dict(saved["writer"])
    buffer.sampler.load_state_dict(saved.get("sampler", {}))  # none before prioritized replay
