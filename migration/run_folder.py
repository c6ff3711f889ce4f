"""The training run folder: the one module that knows its layout.

A run folder (Hydra's output folder of ``python -m migration.train``) holds::

    .hydra/config.yaml        the composed config (.hydra/resumed/ for each resumed start)
    tensorboard/              TensorBoard event files (episode/*, train/*, eval/* scalars)
    episodes.csv              one row per finished training episode
    evaluations.csv           one row per periodic evaluation of the deterministic policy
    checkpoints/last.pt       the training state (with buffer-<frames>-<id>/, its replay buffer)
    checkpoints/best.pt       the policy of the best evaluation return (the paper's choice)
    checkpoints/solved.pt     the first policy whose evaluation met the `solved` bar
    eval/                     metrics.json and figures of the policy training ended on
    eval-<checkpoint>/        the same for another checkpoint evaluated by hand
    failed.json               in a sweep's job folder: why that job failed
    .writer.lock, .writer.pid the lock of the one process writing into the folder, and its id

Each log's writer and reader live side by side here, with the loading of a run's config and
what a resumed run may override. One process at a time writes into a run folder (a training or
an evaluation: :meth:`RunFolder.writer_lock`).
"""

from __future__ import annotations

import csv
import io
import math
import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from filelock import FileLock, Timeout
from omegaconf import OmegaConf
from tensordict import TensorDictBase

from migration import build, schema
from migration.atomic import TEMPORARY_SUFFIX, write_atomic, write_text_atomic
from migration.checkpoint import CheckpointError, load_checkpoint, load_state, one_line
from migration.checks import require
from migration.envs import ARRIVED, OUTCOME_NAMES

BEST, LAST, SOLVED = "best.pt", "last.pt", "solved.pt"  # the checkpoints a run keeps
CHECKPOINTS = (BEST, LAST, SOLVED)
# Overrides a resumed run accepts; anything else would change what the checkpoint trained.
RESUME_OVERRIDES = ("resume", "train.total_frames", "train.threads", "debug")


class RunFolderBusy(RuntimeError):
    """Another process is writing into the run folder."""


class RunFolder:
    """Paths of one training run folder (nothing is created until something is written)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.config_yaml = self.root / ".hydra" / "config.yaml"
        self.checkpoints = self.root / "checkpoints"
        self.last = self.checkpoints / LAST  # the training state
        self.episodes_csv = self.root / "episodes.csv"
        self.evaluations_csv = self.root / "evaluations.csv"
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

    def discard_beyond_checkpoint(self, frames: int, live_buffer: Path) -> None:
        """Remove what a killed process wrote after its last checkpoint (at ``frames``, with
        ``live_buffer``): temporary files of unfinished atomic writes, replay buffer folders
        no checkpoint names, and TensorBoard scalars of steps after ``frames`` (which the
        resumed run writes again). ``episodes.csv`` and ``evaluations.csv`` are cut when read."""
        for path in self.root.rglob(f".*{TEMPORARY_SUFFIX}"):
            if path.is_file():
                path.unlink()
        self.remove_buffers_except(live_buffer)
        for path in sorted(self.tensorboard_events.rglob("events.out.tfevents.*")):
            cut_tensorboard_events(path, frames)

    @contextmanager
    def writer_lock(self) -> Iterator[None]:
        """Hold the folder for this process while it writes into it (a training or an
        evaluation); another process asking is refused at once with :class:`RunFolderBusy`
        naming the holder's process id. A process may take it again while it holds it."""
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

    def load_config(self) -> schema.TrainConfig:
        """The typed config the run was trained with (``.hydra/config.yaml``)."""
        if not self.config_yaml.is_file():
            raise FileNotFoundError(
                f"{self.root} is not a training run folder: no {self.config_yaml}"
            )
        return schema.typed_config(OmegaConf.load(self.config_yaml))

    def remove_if_unused(self) -> None:
        """Remove the folder if it holds nothing but Hydra's ``.hydra/`` and the writer lock
        (a refused or interrupted start)."""
        remove_if_unused(self.root, {".hydra", self.lock_file.name})

    def has_checkpoint(self) -> bool:
        return self.last.is_file()

    def hydra_files(self) -> dict[str, str]:
        """The text of each file Hydra wrote into ``.hydra/`` when the run started (its
        config, overrides and Hydra's own settings), which every checkpoint keeps."""
        folder = self.config_yaml.parent
        return {p.name: p.read_text() for p in sorted(folder.glob("*.yaml")) if p.is_file()}

    def put_back_hydra_files(self) -> bool:
        """Write back the ``.hydra/`` files kept in ``last.pt`` over those a refused start's
        Hydra wrote (it writes them before any check can run); False if it kept none."""
        kept = load_checkpoint(self.last).get("hydra_files")
        for name, text in (kept or {}).items():
            write_text_atomic(self.config_yaml.parent / name, text)
        return bool(kept)

    def final_checkpoint(self, cfg: schema.TrainConfig) -> str:
        """The policy the run's training ended on (see :func:`final_checkpoint`)."""
        return final_checkpoint(cfg.train.stop_when_solved, self.checkpoint(SOLVED).is_file())

    def load_policy(self, cfg: schema.TrainConfig, env: Any, checkpoint: str) -> Any:
        """The actor of ``checkpoints/<checkpoint>``, built for ``cfg`` and sized for ``env``."""
        actor, _ = build.make_networks(cfg.agent, env, cfg.device)
        path = self.checkpoint(checkpoint)
        load_state(actor, load_checkpoint(path)["actor"], path)
        return actor


def cut_tensorboard_events(path: Path, up_to_step: int) -> None:
    """Rewrite a TensorBoard event file without its scalars of steps after ``up_to_step``
    (and without a last record cut short by a kill); a file with none is left as it is."""
    from tensorboard.backend.event_processing.event_file_loader import LegacyEventFileLoader
    from tensorboard.summary.writer.record_writer import RecordWriter

    events = list(LegacyEventFileLoader(str(path)).Load())
    kept = [e for e in events if not e.HasField("summary") or e.step <= up_to_step]
    if len(kept) == len(events) and path.stat().st_size == _records_size(kept):
        return

    def write(file) -> None:
        writer = RecordWriter(file)
        for event in kept:
            writer.write(event.SerializeToString())

    write_atomic(path, write)


def _records_size(events: list) -> int:
    """Bytes of ``events`` as TFRecords: a length (8), its CRC (4), the data, its CRC (4)."""
    return sum(16 + e.ByteSize() for e in events)


def remove_if_unused(folder: Path, hydra_files: set[str]) -> None:
    """Remove a Hydra output folder of a refused start: one holding nothing but the files
    Hydra wrote before the start was refused (``hydra_files``, names in the folder)."""
    if folder.is_dir() and {p.name for p in folder.iterdir()} <= hydra_files:
        shutil.rmtree(folder, ignore_errors=True)


def final_checkpoint(stop_when_solved: bool, solved: bool) -> str:
    """The policy the end of training evaluates: the first to meet the bar when training stops
    there (``train.stop_when_solved``), else the best evaluation return (the paper's choice)."""
    return SOLVED if stop_when_solved and solved else BEST


def resumed_config(config: schema.TrainConfig, overridden: list[str]) -> schema.TrainConfig:
    """The stored config of the run named by ``config.resume``, with the overrides a resume
    accepts (``overridden``: the keys given on the command line)."""
    run = RunFolder(config.resume)
    require(run.root.is_dir(), "resume", str(run.root), "an existing training run folder")
    require(
        run.has_checkpoint(), "resume", str(run.root), "a training run folder with a checkpoint"
    )
    for key in overridden:
        require(
            key in RESUME_OVERRIDES or key.startswith("hydra."),
            key,
            "(overridden)",
            f"a resumed run keeps its config; only {RESUME_OVERRIDES}",
        )
    stored = run.load_config()
    stored.resume = config.resume
    stored.debug = config.debug
    for key in ("total_frames", "threads"):
        if f"train.{key}" in overridden:
            setattr(stored.train, key, getattr(config.train, key))
    return stored


# ------------------------------------------------------------------------------ episodes.csv
EPISODE_COLUMNS = ("frame", "return", "outcome", "arrival_time", "E_propel", "released_at_start")


class EpisodeLog:
    """``episodes.csv``: a row per finished training episode, kept in memory, written atomically
    at every checkpoint (so that it never runs ahead of the training state)."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[tuple] = []

    def add(self, batch: TensorDictBase, frames_before: int) -> list[tuple]:
        """Append a row per episode that ended in ``batch`` ``[N, T]``; return the new rows."""
        nxt = batch["next"]
        agent, step = nxt["done"].squeeze(-1).nonzero(as_tuple=True)
        ended = nxt[agent, step]
        frames = frames_before + (step + 1) * batch.shape[0]
        outcome = ended["outcome"].squeeze(-1)
        arrival = torch.where(outcome == ARRIVED, ended["time"].squeeze(-1), torch.nan)
        new = sorted(
            zip(
                frames.tolist(),
                ended["episode_return"].squeeze(-1).tolist(),
                [OUTCOME_NAMES[o] for o in outcome.tolist()],
                arrival.tolist(),
                ended["E_propel"].squeeze(-1).tolist(),
                [int(s) for s in ended["released_at_start"].squeeze(-1).tolist()],
                strict=True,
            ),
            key=lambda row: row[0],
        )
        self.rows.extend(new)
        return new

    def load(self, up_to_frame: int) -> None:
        """Read back the rows of a run being resumed, up to its checkpoint."""

        def parse(r: dict[str, str]) -> tuple:
            arrival = float(r["arrival_time"]) if r["arrival_time"] else math.nan
            return (int(r["frame"]), float(r["return"]), r["outcome"], arrival,
                    float(r["E_propel"]), int(r["released_at_start"]))  # fmt: skip

        self.rows += [row for row in parsed_rows(self.path, parse) if row[0] <= up_to_frame]

    def write(self) -> None:
        text = io.StringIO()
        writer = csv.writer(text)
        writer.writerow(EPISODE_COLUMNS)
        for frame, ret, outcome, arrival, energy, at_start in self.rows:
            arrival_text = "" if math.isnan(arrival) else repr(arrival)
            writer.writerow([frame, repr(ret), outcome, arrival_text, repr(energy), at_start])
        write_text_atomic(self.path, text.getvalue())


def read_episodes(path: Path) -> dict[str, np.ndarray]:
    """``episodes.csv`` as columns: ``frame``, ``return``, ``outcome`` and ``released_at_start``."""
    rows = parsed_rows(
        path, lambda r: (int(r["frame"]), float(r["return"]), r["outcome"], r["released_at_start"])
    )
    return {
        "frame": np.array([r[0] for r in rows], dtype=np.int64),
        "return": np.array([r[1] for r in rows]),
        "outcome": np.array([r[2] for r in rows], dtype=object),
        "released_at_start": np.array([r[3] == "1" for r in rows], dtype=bool),
    }


def parsed_rows(path: Path, parse: Any) -> list:
    """``parse(row)`` of each row of a CSV log; a row it cannot parse (a log edited by hand or
    cut short) is refused naming the file and the line, never skipped."""
    with open(path, newline="") as file:
        reader = csv.DictReader(file)
        try:
            return [parse(row) for row in reader]
        except (ValueError, KeyError, TypeError) as error:
            raise CheckpointError(
                f"{path} is damaged at line {reader.line_num} ({one_line(error)})"
            ) from None


# --------------------------------------------------------------------------- evaluations.csv
# The per-phase columns are the cumulative wall-clock seconds of this process in each phase of
# the training loop (collecting, updating, evaluating, checkpointing, logging).
PHASES = ("collect", "update", "eval", "checkpoint", "log")
EVALUATION_COLUMNS = (
    "frames",
    "updates",
    "wall_time",
    "unix_time",
    "return",
    "success_rate",
    "arrival_time",
    "energy_ratio",
    "angle_correlation",
    "solved",
    *(f"{phase}_s" for phase in PHASES),
)


class EvaluationLog:
    """``evaluations.csv``: one row per policy evaluated, rewritten atomically."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[str] = []

    def add(self, *metrics: dict[str, Any]) -> None:
        """Rows for the evaluations' ``metrics``, written with one rewrite of the file."""
        for row in metrics:
            self.rows.append(",".join(_cell(row.get(k)) for k in EVALUATION_COLUMNS))
        write_text_atomic(self.path, "\n".join([",".join(EVALUATION_COLUMNS), *self.rows]) + "\n")

    def load(self, up_to_frame: int) -> None:
        """Read back the rows up to a checkpoint (older runs' rows lack the phase columns)."""
        self.rows = [
            ",".join(_cell(row.get(k)) for k in EVALUATION_COLUMNS)
            for row in read_evaluations(self.path)
            if row["frames"] <= up_to_frame
        ]


def _cell(value: Any) -> str:
    return "" if value is None else str(value)


def read_evaluations(path: Path) -> list[dict[str, Any]]:
    """Rows of ``evaluations.csv`` with numbers as numbers (None where empty), ``solved`` bool."""
    if not Path(path).is_file():
        return []

    def value(key: str, text: str | None) -> Any:
        if key == "solved":
            return text == "True"
        if text in (None, "", "None"):
            return None
        return int(text) if key in ("frames", "updates") else float(text)

    return parsed_rows(path, lambda row: {key: value(key, text) for key, text in row.items()})
