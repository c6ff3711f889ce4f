"""The logs of a training run: ``episodes.csv`` and ``evaluations.csv`` (written atomically,
read back up to a checkpoint when a run resumes), ``failures.pt`` (the paths of the first
validation releases that failed) and the cutting of TensorBoard event files back to a
checkpoint. Where they lie is :class:`migration.run_folder.RunFolder`'s."""

from __future__ import annotations

import csv
import io
import math
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from migration.atomic import save_torch_atomic, write_atomic, write_text_atomic
from migration.checks import DamagedFileError, one_line
from migration.envs import ARRIVED, OUTCOME_NAMES

# ------------------------------------------------------------------------------ failures.pt
FAILURES_KEPT = 2  # the failed releases Fig-RB-training draws as insets


def keep_failures(path: Path, evaluations: list, frames: list[int]) -> None:
    """Add to ``failures.pt`` the failed episodes of ``evaluations`` (validation evaluations
    of policies after ``frames`` frames, in update order) until it holds
    :data:`FAILURES_KEPT`: each its ``frames``, ``episode``, ``outcome``, ``release_time`` and
    ``position`` ``[K+1, 2]``. The first failures of training are kept, as the paper's
    Fig-RB-training shows; an episode already kept (an evaluation repeated by a resumed run) is
    not kept twice."""
    kept = read_failures(path)
    seen = {(f["frames"], f["episode"]) for f in kept}
    for evaluation, frame in zip(evaluations, frames, strict=True):
        for i, episode in enumerate(evaluation.smart):
            if len(kept) < FAILURES_KEPT and not episode["arrived"] and (frame, i) not in seen:
                kept.append(
                    {
                        "frames": int(frame),
                        "episode": i,
                        "outcome": episode["outcome"],
                        "release_time": float(episode["release_time"]),
                        "position": episode["position"].detach().cpu().clone(),
                    }
                )
                seen.add((frame, i))
                save_torch_atomic(path, {"failures": kept})


def read_failures(path: Path) -> list[dict[str, Any]]:
    """The failures kept in ``failures.pt`` (:func:`keep_failures`); none where there is no
    file. A file that does not load or holds anything else is a :class:`DamagedFileError`."""
    if not path.is_file():
        return []
    try:
        data = torch.load(path, weights_only=True)
        failures = data["failures"]
        ok = isinstance(failures, list) and all(
            isinstance(f, dict) and isinstance(f.get("position"), torch.Tensor) for f in failures
        )
    except (OSError, RuntimeError, KeyError, TypeError, EOFError, pickle.UnpicklingError) as error:
        raise DamagedFileError(f"{path} is damaged ({one_line(error)})") from None
    if not ok:
        raise DamagedFileError(f"{path} is damaged: not a list of failed episodes")
    return failures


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
            raise DamagedFileError(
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
    "arrival_time_median",
    "energy_ratio_median",
    "angle_correlation_median",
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


# ---------------------------------------------------------------------- TensorBoard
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
