"""The errors of refused input, shared by every entry point: a configuration value out of range,
a damaged file of a run folder; and the one-line form of an error's message."""

from __future__ import annotations

import math
import os
from dataclasses import fields, is_dataclass
from pathlib import Path, PurePosixPath
from typing import Any

MAX_SEED = 2**63 - 1  # torch.manual_seed and torch.Generator.manual_seed take a 64-bit integer


class ConfigError(ValueError):
    """A configuration value outside its allowed range; the one-line message names the field."""


class DamagedFileError(ValueError):
    """A file of a run folder that does not parse, or does not match what was recorded when it
    was written; the message names the file. Refused, never repaired."""


def path_within(folder: Path, name: str, what: str) -> Path:
    """``folder / name`` for a relative ``name`` read from a file (a stored file name), refused
    with :class:`DamagedFileError` unless it stays inside ``folder``: no absolute path, no
    ``..``, no empty part, and no symbolic link on the way (a received folder's links are not
    followed)."""
    parts = PurePosixPath(name).parts if isinstance(name, str) else ()
    if not parts or PurePosixPath(name).is_absolute() or any(p in ("..", ".", "") for p in parts):
        raise DamagedFileError(f"{what} {name!r} is not a file name inside {folder}")
    path = Path(folder)
    for part in parts:
        path = path / part
        if path.is_symlink():
            raise DamagedFileError(f"{what} {name!r} is a symbolic link: not followed")
    return path


def folder_entries(folder: Path) -> list[Path]:
    """Every file and folder inside ``folder``, relative to it; links are listed, not followed."""
    return [
        Path(root, name).relative_to(folder)
        for root, dirs, files in os.walk(folder, followlinks=False)
        for name in dirs + files
    ]


def symbolic_links(folder: Path) -> list[str]:
    """The symbolic links anywhere inside ``folder`` (itself excluded), relative to it."""
    return sorted(r.as_posix() for r in folder_entries(folder) if (folder / r).is_symlink())


def refuse_links(folder: Path) -> None:
    """Refuse a folder that holds a symbolic link, with :class:`DamagedFileError`: a write
    through a link in a received folder would land outside it."""
    links = symbolic_links(folder) if folder.is_dir() else []
    if links:
        shown = ", ".join(f"{name} -> {os.readlink(folder / name)}" for name in links[:3])
        raise DamagedFileError(
            f"{folder} holds a symbolic link ({shown}): links in a run folder are not "
            "followed; remove it or copy the folder without links"
        )


def one_line(error: BaseException) -> str:
    """``"<type>: <first line of the message>"``, at most 200 characters of it."""
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0][:200] if text else ''}"


def require(ok: bool, key: str, value: Any, allowed: str) -> None:
    """Raise :class:`ConfigError` ``"<key>=<value> is not allowed: <allowed>"`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key}={value!r} is not allowed: {allowed}")


def require_finite(node: Any, prefix: str = "") -> None:
    """Refuse a NaN or infinite float anywhere in a (nested) dataclass config."""
    for f in fields(node):
        value, key = getattr(node, f.name), f"{prefix}{f.name}"
        if is_dataclass(value):
            require_finite(value, f"{key}.")
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            if isinstance(v, float):
                require(math.isfinite(v), key, value, "a finite number")
