"""Benchmark records: ``{"name", "value", "unit", "limit", "ratio"}`` (limit: the run's ceiling)."""

from __future__ import annotations

import os
import platform
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from migration.atomic import write_json_atomic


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
    The same code runs about twice as fast on one 2-core machine as on another
    (docs/benchmarks.md), so no figure means much without it."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            names = [
                line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")
            ]
        model = names[0] if names else model
    except OSError:
        pass
    capability = torch.backends.cpu.get_cpu_capability()
    cores = len(os.sched_getaffinity(0))  # as schema.threads_per_job counts them
    return Record(f"machine/{model}, {capability}, torch {torch.__version__}", cores, "cores")


def report(records: list[Record], json_path: str | Path | None) -> None:
    """Print the records, the machine's first, and, if asked, write them as a JSON list."""
    records = [machine(), *records]
    for record in records:
        print(record)
    if json_path:
        write_json_atomic(json_path, [r.as_dict() for r in records])
