"""Checkpoints and the on-disk replay buffer: written atomically, read without running code and
verified against what was recorded when they were written. What a checkpoint holds and where it
goes in a run folder is :mod:`migration.persistence`'s.

A checkpoint is a ``torch.save`` of plain containers of tensors and numbers, loaded back with
``torch.load(weights_only=True)``, which refuses any pickled object that is not one of those;
it carries the SHA-256 of its own content (:func:`content_digest`). The replay buffer is kept as
TensorDict memory maps (raw arrays plus JSON metadata), read back as plain arrays
(:func:`read_tensor_folder`: no pickle, whatever the metadata says); ``last.pt`` records the
size and SHA-256 of each of its files. A mismatch is refused with :class:`CheckpointError`, never
repaired. Checkpoints written before these records existed load unverified.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from migration.atomic import write_atomic
from migration.checks import DamagedFileError, one_line, path_within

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
    checking every file against its record (older checkpoints have none). The arrays are read
    by :func:`read_tensor_folder`, which runs no code from the folder."""
    files = saved.get("files", {})
    if not isinstance(files, dict):
        raise CheckpointError(f"{directory}: the checkpoint's record of its files is damaged")
    for name, record in files.items():
        verify_file(path_within(directory, name, "a replay buffer file"), record)
    if saved["size"]:
        if not (directory / "meta.json").is_file():
            raise CheckpointError(f"the replay buffer of this checkpoint is missing: {directory}")
        data = read_tensor_folder(directory)
        if data.shape[0] != saved["size"]:
            raise CheckpointError(
                f"{directory} holds {data.shape[0]} transitions, not {saved['size']}"
            )
        buffer.extend(data)
    buffer.writer.load_state_dict(saved["writer"])
    buffer.sampler.load_state_dict(saved.get("sampler", {}))  # none before prioritized replay


# The dtypes a replay buffer's arrays are stored in (TensorDict's memory-map metadata names them).
STORED_TENSOR_DTYPES = {
    f"torch.{name}": getattr(torch, name)
    for name in ("float16", "bfloat16", "float32", "float64", "uint8", "int8", "int16",
                 "int32", "int64", "bool")
}  # fmt: skip


def read_tensor_folder(directory: Path) -> TensorDict:
    """A folder written by ``TensorDict.memmap`` (``meta.json`` and one raw ``<key>.memmap``
    array per entry, a sub-folder per nested TensorDict), read as plain arrays, copied into
    memory.

    ``TensorDict.load_memmap`` would unpickle what the metadata names (a non-tensor entry is a
    pickle file): a received folder must not run code, so only tensors of the dtypes of
    :data:`STORED_TENSOR_DTYPES`, on the CPU, not nested, are read, each from a file of exactly
    its size, and any other entry, file or link is refused with :class:`CheckpointError`.
    """
    meta_path = path_within(directory, "meta.json", "a replay buffer's metadata")
    try:
        meta = json.loads(meta_path.read_text())
        batch = [int(n) for n in meta["shape"]]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise CheckpointError(
            f"{meta_path} is damaged: no readable metadata ({one_line(error)})"
        ) from None
    entries, nested, expected = {}, {}, {"meta.json"}
    for key, entry in meta.items():
        if key in ("shape", "device", "_type", "_format_version", "_class"):
            continue
        if not isinstance(entry, dict) or not key.isidentifier():
            raise CheckpointError(f"{meta_path}: entry {key!r} is not a tensor")
        if entry.get("type") == "TensorDict" and set(entry) == {"type"}:
            nested[key] = read_tensor_folder(path_within(directory, key, "a nested entry"))
            expected.add(key)
            continue
        dtype, shape = STORED_TENSOR_DTYPES.get(entry.get("dtype")), entry.get("shape")
        unlike = (
            f"a {entry['type']} entry" if "type" in entry
            else f"of dtype {entry.get('dtype')}" if dtype is None
            else f"on {entry.get('device')}" if entry.get("device") != "cpu"
            else "nested" if entry.get("is_nested") is not False
            else f"of shape {shape}"
            if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape)
            else None
        )  # fmt: skip
        if unlike:
            raise CheckpointError(
                f"{meta_path}: entry {key!r} is not a plain CPU tensor ({unlike}); a replay "
                "buffer holds tensors only, nothing to unpickle"
            )
        path = path_within(directory, f"{key}.memmap", "a replay buffer array")
        numel = math.prod(shape)
        size = numel * dtype.itemsize
        if not path.is_file() or path.stat().st_size != size:
            found = path.stat().st_size if path.is_file() else "no"
            raise CheckpointError(f"{path} is damaged: {found} bytes, not the {size} of {shape}")
        entries[key] = torch.from_file(str(path), size=numel, dtype=dtype).reshape(shape).clone()
        expected.add(path.name)
    unexpected = sorted(p.name for p in directory.iterdir() if p.name not in expected)
    if unexpected:
        raise CheckpointError(f"{directory} holds files no tensor names: {unexpected}")
    try:
        # the tensors first, then the nested entries: the key order TensorDict.load_memmap gives
        return TensorDict({**entries, **nested}, batch_size=batch)
    except (RuntimeError, ValueError) as error:
        raise CheckpointError(f"{directory} is not one batch ({one_line(error)})") from None
