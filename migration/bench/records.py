"""Benchmark records: ``{"name", "value", "unit", "limit", "ratio"}`` (limit: the run's ceiling)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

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


def report(records: list[Record], json_path: str | Path | None) -> None:
    """Print the records and, if asked, write them as a JSON list."""
    for record in records:
        print(record)
    if json_path:
        write_json_atomic(json_path, [r.as_dict() for r in records])
