"""The training run folder: the one module that knows its layout.

A run folder (Hydra's output folder of ``python -m migration.train``) holds::

    .hydra/config.yaml        the composed config (.hydra/resumed/ for each resumed start)
    tensorboard/              TensorBoard event files (episode/*, train/*, eval/* scalars)
    episodes.csv              one row per finished training episode
    evaluations.csv           one row per periodic evaluation of the deterministic policy
    failures.pt               the paths of the first validation releases that failed
    checkpoints/last.pt       the training state (with buffer-<frames>-<id>/, its replay buffer)
    checkpoints/best.pt       the policy of the best evaluation return (the paper's choice)
    checkpoints/solved.pt     the first policy whose evaluation met the `solved` bar
    eval/                     metrics.json and figures of the policy training ended on
    eval-<checkpoint>/        the same for another checkpoint evaluated by hand
    failed.json               in a sweep's job folder: why that job failed
    .writer.lock, .writer.pid the lock of the one process writing into the folder, and its id

This module is the layout and the lock alone: paths, and the removal of files by their place in
the layout; it builds nothing and knows no file format (the logs: :mod:`migration.logs`; the
checkpoints: :mod:`migration.checkpoint`; saving and restoring a training in the folder:
:mod:`migration.persistence`). One process at a time writes into a run folder (a training or an
evaluation: :meth:`RunFolder.writer_lock`).
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from filelock import FileLock, Timeout

from migration.atomic import TEMPORARY_SUFFIX, write_text_atomic
from migration.checks import refuse_links, require

BEST, LAST, SOLVED = "best.pt", "last.pt", "solved.pt"  # the checkpoints a run keeps
CHECKPOINTS = (BEST, LAST, SOLVED)


class RunFolderBusy(RuntimeError):
    """Another process is writing into the run folder."""


class RunFolder:
    """Paths of one training run folder (nothing is created until something is written)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.hydra = self.root / ".hydra"  # Hydra's files of the run's start
        self.config_yaml = self.hydra / "config.yaml"
        self.checkpoints = self.root / "checkpoints"
        self.last = self.checkpoints / LAST  # the training state
        self.episodes_csv = self.root / "episodes.csv"
        self.evaluations_csv = self.root / "evaluations.csv"
        self.failures_pt = self.root / "failures.pt"  # the first failed validation releases
        self.failed_json = self.root / "failed.json"  # why a job of a sweep failed
        self.tensorboard = self.root  # TorchRL's logger adds the "tensorboard/" folder itself
        self.tensorboard_events = self.root / "tensorboard"
        self.lock_file = self.root / ".writer.lock"
        self.pid_file = self.root / ".writer.pid"  # the process id of the lock's holder

    def checkpoint(self, name: str) -> Path:
        """``checkpoints/<name>``, one of :data:`CHECKPOINTS`."""
        require(name in CHECKPOINTS, "checkpoint", name, f"one of {list(CHECKPOINTS)}")
        return self.checkpoints / name

    def new_buffer_dir(self, frames: int) -> Path:
        """A folder for the replay buffer of a checkpoint at ``frames``, of a name no folder has
        (a second checkpoint at the same frames never writes into the live one)."""
        while True:
            path = self.checkpoints / f"buffer-{frames}-{secrets.token_hex(4)}"
            if not path.exists():
                return path

    def buffer_dirs(self) -> list[Path]:
        return [p for p in self.checkpoints.glob("buffer-*") if p.is_dir()]

    def remove_buffers_except(self, live: Path) -> None:
        """Remove every replay buffer folder but ``live`` (the one ``last.pt`` names)."""
        for path in self.buffer_dirs():
            if path != live:
                shutil.rmtree(path)

    def remove_temporary_files(self) -> None:
        """Remove the temporary files of atomic writes a killed process left unfinished."""
        for path in self.root.rglob(f".*{TEMPORARY_SUFFIX}"):
            if path.is_file():
                path.unlink()

    def tensorboard_event_files(self) -> list[Path]:
        return sorted(self.tensorboard_events.rglob("events.out.tfevents.*"))

    @contextmanager
    def writer_lock(self) -> Iterator[None]:
        """Hold the folder for this process while it writes into it (a training or an
        evaluation); another process asking is refused at once with :class:`RunFolderBusy`
        naming the holder's process id. A process may take it again while it holds it. A
        folder holding a symbolic link is refused first (:func:`migration.checks.refuse_links`):
        no write, the lock file's included, follows a link out of the folder."""
        refuse_links(self.root)
        if self.root.is_dir() and not os.access(self.root, os.W_OK | os.X_OK):
            raise PermissionError(f"{self.root} is not writable by this user: nothing written")
        self.root.mkdir(parents=True, exist_ok=True)
        lock = FileLock(self.lock_file, timeout=0, is_singleton=True)
        try:
            lock.acquire()
        except Timeout:
            holder = self.pid_file.read_text().strip() if self.pid_file.is_file() else "?"
            raise RunFolderBusy(
                f"{self.root} is in use by process {holder} (a training or an evaluation "
                "writing into it); wait for it to end or stop it"
            ) from None
        try:
            if lock.lock_counter == 1:
                write_text_atomic(self.pid_file, f"{os.getpid()}\n")
            yield
        finally:
            if lock.lock_counter == 1:
                self.pid_file.unlink(missing_ok=True)
            lock.release()

    def eval_dir(self, checkpoint: str, final: str) -> Path:
        """``eval/`` for the policy training ended on (``final``), ``eval-<stem>/`` otherwise."""
        return self.root / ("eval" if checkpoint == final else f"eval-{Path(checkpoint).stem}")

    def open_loop_dir(self) -> Path:
        return self.root / "open_loop"

    @staticmethod
    def metrics_json(evaluation_dir: Path) -> Path:
        """The metrics file of an evaluation folder (``eval/``, ``eval-<name>/``, ...)."""
        return evaluation_dir / "metrics.json"

    def has_checkpoint(self) -> bool:
        return self.last.is_file()

    def hydra_files(self) -> dict[str, str]:
        """The text of each file Hydra wrote into ``.hydra/`` when the run started (its
        config, overrides and Hydra's own settings), which every checkpoint keeps."""
        return {p.name: p.read_text() for p in sorted(self.hydra.glob("*.yaml")) if p.is_file()}

    def final_checkpoint(self, stop_when_solved: bool) -> str:
        """The policy the run's training ended on (see :func:`final_checkpoint`)."""
        return final_checkpoint(stop_when_solved, self.checkpoint(SOLVED).is_file())


def final_checkpoint(stop_when_solved: bool, solved: bool) -> str:
    """The policy the end of training evaluates: the first to meet the bar when training stops
    there (``train.stop_when_solved``), else the best evaluation return (the paper's choice)."""
    return SOLVED if stop_when_solved and solved else BEST
