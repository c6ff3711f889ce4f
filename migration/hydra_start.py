"""The start of a Hydra app in its output folder, before Hydra writes into it.

Hydra makes the output folder and writes its ``config.yaml``, ``hydra.yaml`` and
``overrides.yaml`` before the app can check anything. :class:`StartGuard` (a Hydra callback:
``hydra.callbacks`` in ``conf/train.yaml``, ``conf/simulate.yaml`` and ``conf/record.yaml``)
runs first:

- it refuses, in one line and with exit status 2, an output folder that is a file, a resumed
  folder that does not exist, and a folder holding a symbolic link (a received folder's links
  are never followed: a write through one would land outside the folder);
- it remembers what the folder held and the bytes of the small files Hydra is about to
  overwrite, so that a refused start removes only what this process created and puts back what
  it overwrote (:func:`undo_start`), never a user's own files.
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from migration.checks import DamagedFileError, folder_entries, refuse_links

# Files of at most this size under the folder's Hydra subfolders are kept to be put back.
KEPT_FILE_BYTES = 1 << 20


@dataclass
class FolderBefore:
    """What an output folder held when the process started (paths relative to it)."""

    existed: bool
    entries: set[str] = field(default_factory=set)
    texts: dict[str, bytes] = field(default_factory=dict)  # files Hydra may overwrite


_BEFORE: dict[Path, FolderBefore] = {}  # by resolved folder, for this process's starts


class UnsafeFolder(ValueError):
    """An output folder the process must not write into (a file, a missing resumed folder)."""


def remember(folder: Path, hydra_subdirs: tuple[str, ...]) -> None:
    """Record what ``folder`` holds now and the small files under ``hydra_subdirs``."""
    folder = folder.resolve()
    before = FolderBefore(existed=folder.is_dir())
    for relative in folder_entries(folder):
        before.entries.add(relative.as_posix())
        path = folder / relative
        if (
            relative.parts[0] in hydra_subdirs
            and path.is_file()
            and not path.is_symlink()
            and path.stat().st_size <= KEPT_FILE_BYTES
        ):
            before.texts[relative.as_posix()] = path.read_bytes()
    _BEFORE[folder] = before


def undo_start(folder: Path) -> None:
    """Put ``folder`` back as it was before this process's start: remove every file and folder
    it did not hold then, and put back the bytes of the files this start overwrote. A folder
    this process did not :func:`remember` is left as it is."""
    folder = folder.resolve()
    before = _BEFORE.pop(folder, None)
    if before is None or not folder.is_dir():
        return
    for name, data in before.texts.items():
        path = folder / name
        if path.is_file() and not path.is_symlink() and path.read_bytes() != data:
            path.write_bytes(data)
    created = [folder / r for r in folder_entries(folder) if r.as_posix() not in before.entries]
    for path in sorted(created, key=lambda p: len(p.parts), reverse=True):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    if not before.existed and not any(folder.iterdir()):
        folder.rmdir()


class StartGuard(Callback):
    """Hydra callback: check the run's output folder and remember it before Hydra writes."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        resume = OmegaConf.select(config, "resume", default=None)
        try:
            if resume:
                path = Path(str(resume))
                if not path.is_dir():
                    what = "a file" if path.exists() else "missing"
                    raise UnsafeFolder(
                        f"resume={resume!r} is not allowed: an existing training run folder "
                        f"({what})"
                    )
            folder = Path(str(OmegaConf.select(config, "hydra.run.dir")))
            if folder.exists() and not folder.is_dir():
                raise UnsafeFolder(f"hydra.run.dir={str(folder)!r} is not allowed: a folder")
            refuse_links(folder)
        except (UnsafeFolder, DamagedFileError) as error:
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)
        subdir = Path(str(OmegaConf.select(config, "hydra.output_subdir") or ".hydra"))
        remember(folder, (subdir.parts[0],))
