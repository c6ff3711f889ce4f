"""Wall-clock time until the default double-gyre agent meets the bar.

``python -m migration.bench train [--json FILE] [--budget SECONDS] [train overrides ...]`` runs
``python -m migration.train`` with its defaults (plus any overrides) in a fresh run folder and
reports the time from launching the command to the first evaluation of the deterministic policy
from the paper's start that meets ``solved`` (success, energy ratio, angle correlation, arrival
time; see ``SolvedConfig``), with that evaluation's return and arrival time.
"""

from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from migration.bench.records import Record, report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench train", description=__doc__)
    parser.add_argument("--json", help="write the records to this file")
    parser.add_argument("--budget", type=float, default=1800, help="give up after this many s")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for migration.train")
    args = parser.parse_args(argv)

    run_dir = Path(tempfile.mkdtemp(prefix="bench-train-"))
    command = [
        sys.executable,
        "-m",
        "migration.train",
        "train.stop_when_solved=true",
        f"hydra.run.dir={run_dir}",
        *args.overrides,
    ]
    print("running:", " ".join(command), flush=True)
    launched = time.time()
    try:
        subprocess.run(command, check=True, timeout=args.budget)
    except subprocess.TimeoutExpired:
        print(f"stopped after the budget of {args.budget:.0f} s", flush=True)
    with open(run_dir / "evaluations.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    solved = [r for r in rows if r["solved"] == "True"]
    row = solved[0] if solved else max(rows, key=lambda r: float(r["return"]))
    seconds = float(row["unix_time"]) - launched if solved else math.nan

    def number(key: str) -> float:
        return float(row[key]) if row[key] not in ("", "None") else math.nan

    print("first solved evaluation:" if solved else "never solved; the best evaluation:")
    at = "solved" if solved else "best"
    report(
        [
            Record("train/seconds_to_solved", seconds, "s"),
            Record(f"train/frames_at_{at}", number("frames"), "frames"),
            Record(f"train/updates_at_{at}", number("updates"), "updates"),
            Record("train/return", number("return"), ""),
            Record("train/arrival_time", number("arrival_time"), "t"),
            Record("train/energy_ratio", number("energy_ratio"), ""),
            Record("train/angle_correlation", number("angle_correlation"), ""),
        ],
        args.json,
    )


if __name__ == "__main__":
    main()
