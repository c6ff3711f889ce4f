"""Atomic file writes: a crash mid-write never leaves a truncated file behind.

A write goes to a temporary file ``.<name>.<random>.tmp`` beside its target, renamed onto it
when complete; a process killed before the rename leaves that file, which the next start of
its owner removes (:data:`TEMPORARY_SUFFIX`). The file gets the mode the user's umask gives,
as ``open()`` would.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import torch

TEMPORARY_SUFFIX = ".tmp"


def write_atomic(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMPORARY_SUFFIX)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp's 0600, as open() would make it
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def current_umask() -> int:
    """The process's umask (read by setting it, then setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_atomic(path, lambda file: file.write(text.encode()))


def write_json_atomic(path: str | Path, data: Any) -> Path:
    """Strict JSON: a float that is NaN or infinite (a figure not measured) is written as null."""
    text = json.dumps(_finite_or_null(data), indent=2, sort_keys=False, allow_nan=False)
    return write_text_atomic(path, text + "\n")


def _finite_or_null(data: Any) -> Any:
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: _finite_or_null(value) for key, value in data.items()}
    if isinstance(data, list | tuple):
        return [_finite_or_null(value) for value in data]
    return data


def save_torch_atomic(path: str | Path, obj: Any) -> Path:
    """``torch.save`` through a temporary file; load it back with ``weights_only=True``."""
    return write_atomic(path, lambda file: torch.save(obj, file))


def savefig_atomic(path: str | Path, figure: Any, **kwargs: Any) -> Path:
    """Save a matplotlib figure atomically (format taken from the suffix of ``path``)."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    return write_atomic(path, lambda file: figure.savefig(file, format=fmt, **kwargs))
