"""The suites' results: ``{"name", "value", "unit", "limit", "ratio"}`` records (limit: the
run's ceiling), printed and, with ``--json FILE``, written as a JSON list.

The list starts with the machine (:func:`machine`) and the command that ran the suite, with
its date (:func:`provenance`); ``python -m migration.bench report`` reads the lists back
(:mod:`migration.bench.report`).
"""

from __future__ import annotations

import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from migration.atomic import write_json_atomic
from migration.machine import cpu_model

MACHINE_PREFIX = "machine/"
COMMAND_PREFIX = "command/"
COMMAND_UNIT = "unix time"  # the command record's value: when the suite finished, in UTC


@dataclass
class Record:
    """One measured figure. ``limit`` is the ceiling the same run measured for it (or None)."""

    name: str
    value: float
    unit: str
    limit: float | None = None

    @property
    def ratio(self) -> float | None:
        return None if not self.limit else self.value / self.limit

    def as_dict(self) -> dict:
        return {**asdict(self), "ratio": self.ratio}

    def __str__(self) -> str:
        text = f"{self.name:<40s} {self.value:12.4g} {self.unit}"
        if self.limit:
            text += f"   (limit {self.limit:.4g} {self.unit}, ratio {self.ratio:.2f})"
        return text


def machine() -> Record:
    """The machine the figures were measured on, in the record's name (its CPU model, the
    vector instructions torch uses on it, the torch version); the value is its usable cores.
    Machines of the same core count run the same code at different speeds, and a compiled
    update rounds by the CPU's vector instructions, so no figure means much without it."""
    model = cpu_model()
    capability = torch.backends.cpu.get_cpu_capability()
    cores = len(os.sched_getaffinity(0))  # as the training's threads per job count them
    name = f"{MACHINE_PREFIX}{model}, {capability}, torch {torch.__version__}"
    return Record(name, cores, "cores")


def command_line(suite: str, argv: list[str] | None) -> str:
    """``python -m migration.bench <suite> <argv>``, as typed (``argv`` None: the process's own
    arguments, as a suite's ``main`` reads them)."""
    args = sys.argv[1:] if argv is None else argv
    return shlex.join(["python", "-m", "migration.bench", suite, *args])


def provenance(command: str) -> Record:
    """The command that measured the records, in the name; its value the time it finished."""
    return Record(f"{COMMAND_PREFIX}{command}", time.time(), COMMAND_UNIT)


def emit(records: list[Record], json_path: str | Path | None, command: str) -> None:
    """Print the records after the machine and the command and, if asked, write them all as a
    JSON list in that order."""
    records = [machine(), provenance(command), *records]
    for record in records:
        print(record)
    if json_path:
        write_json_atomic(json_path, [r.as_dict() for r in records])
