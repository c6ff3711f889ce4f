"""Wall-clock time until the default double-gyre agent meets the bar, over seeds.

``python -m migration.bench train [--seeds 0-4] [--json FILE] [--budget SECONDS] [--quick]
[--cold] [train overrides ...]`` runs ``python -m migration.train`` with its defaults (plus any
overrides and ``seed=<s>``) once per seed, one after the other, each in a fresh run folder, and
reports for each seed the time from launching the command to the first evaluation of the
deterministic policy on the validation set that meets ``solved`` (the share of its episodes that
arrive, and the medians of the energy ratio, angle correlation and arrival time), with the frames
and updates at that evaluation and its validation figures; then the final evaluation of that
policy on the held-out test set (:mod:`migration.splits`): the same figures, whether they meet
the bar, those of its episode from the paper's start and of its releases over one period, and
how many policies were screened before the chosen one and how many of its 20 nearest snapshots
also met the bar. Over the seeds: the median, min and max of the times, frames and updates, how
many seeds met the bar on validation, and how many on the test set.

A seed that does not meet the bar within ``train.total_frames`` (or ``--budget``) counts as
never: its time is null, and the median and max over the seeds are null once half of them
(or one, for the max) never met it. Where ``evaluations.csv`` has the training loop's
cumulative per-phase wall-clock columns (``collect_s``, ``update_s``, ``eval_s``,
``checkpoint_s``, ``log_s``, which add up to the loop's ``wall_time``), each seed's time is
split into them, plus ``startup_s`` (launch to the loop's start: imports, setup).

Before the seeds, a warm-up training of one batch (``train/warmup_s``) puts the compiled update
of the seeds' config into the compile cache, so that every seed loads it as every training
after the first on a machine does; the first training with a config on a machine compiles it
(``--cold`` measures that: no warm-up).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from migration.bench.arguments import output_file, positive_seconds, seeds
from migration.bench.results import Record, command_line, emit
from migration.logs import PHASES, read_evaluations
from migration.run_folder import RunFolder

# A training that runs in seconds and need not meet the bar (also the test suite's), to which
# each user adds its train.total_frames.
TINY_TRAINING = [
    "env.num_agents=16",
    "env.t_max=3.0",
    "train.steps_per_batch=16",
    "train.init_random_frames=512",
    "train.eval_every_frames=1024",
    "train.checkpoint_every_frames=1024",
    "train.threads=1",
    "agent.hidden_sizes=[16,16]",
    "agent.batch_size=64",
    "agent.updates_per_frame=0.05",
    "agent.compile=false",  # compiling would take longer than the few updates it runs
]
QUICK_OVERRIDES = [*TINY_TRAINING, "train.total_frames=2048", "eval.figures=false"]


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,3,7"`` -> [0, 3, 7]."""
    seeds: list[int] = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        seeds += list(range(int(first), int(last or first) + 1))
    return seeds


def train_command(run_dir: Path, *overrides: str) -> list[str]:
    """``python -m migration.train`` with ``overrides``, into ``run_dir``."""
    return [sys.executable, "-m", "migration.train", *overrides, f"hydra.run.dir={run_dir}"]


def train_one(seed: int, overrides: list[str], budget: float) -> dict[str, Any]:
    """One training run to the bar; its first solved evaluation (or its best one)."""
    run_dir = Path(tempfile.mkdtemp(prefix=f"bench-train-seed{seed}-"))
    command = train_command(run_dir, "train.stop_when_solved=true", f"seed={seed}", *overrides)
    print("running:", " ".join(command), flush=True)
    launched = time.time()
    try:
        subprocess.run(command, check=True, timeout=budget)
    except subprocess.TimeoutExpired:
        print(f"stopped after the budget of {budget:.0f} s", flush=True)
    rows = read_evaluations(RunFolder(run_dir).evaluations_csv)
    solved = [row for row in rows if row["solved"]]
    if solved:
        row = solved[0]
    elif rows:
        row = max(rows, key=lambda r: -math.inf if r["return"] is None else r["return"])
    else:
        row = {}
    metrics_json = RunFolder(run_dir).root / "eval" / "metrics.json"
    final = json.loads(metrics_json.read_text()) if metrics_json.is_file() else {}
    return {
        "seed": seed,
        "run_dir": run_dir,
        "final": final,  # the final evaluation: the test set, and its validation
        "solved": bool(solved),
        "seconds": row["unix_time"] - launched if solved else math.nan,
        "since_launch": row["unix_time"] - launched if row else math.nan,
        "row": row,
    }


def warm_up(overrides: list[str], budget: float) -> float:
    """Seconds of one short training with the seeds' config, so that its compiled update is in
    the compile cache (:mod:`migration.agents.compile_cache`) before the first timed seed, as it
    is for every training after the first on a machine: one collector batch and its updates, no
    figures."""
    run_dir = Path(tempfile.mkdtemp(prefix="bench-train-warmup-"))
    command = train_command(
        run_dir,
        *overrides,
        "train.init_random_frames=0",
        "train.total_frames=1",  # one collector batch, and its updates
        "eval.figures=false",
    )
    print("warming the compile cache:", " ".join(command), flush=True)
    launched = time.time()
    try:
        subprocess.run(command, check=True, timeout=budget, stdout=subprocess.DEVNULL)
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)
    return time.time() - launched


def seed_records(result: dict[str, Any]) -> list[Record]:
    """Records of one seed: time, frames, updates, metrics and the split of its wall-clock."""
    row, tag = result["row"], f"train/seed={result['seed']}"

    def number(key: str) -> float:
        return math.nan if row.get(key) is None else float(row[key])

    records = [
        Record(f"{tag}/seconds_to_solved", result["seconds"], "s"),
        Record(f"{tag}/frames", number("frames"), "frames"),
        Record(f"{tag}/updates", number("updates"), "updates"),
    ]
    for key, unit in VALIDATION_FIGURES:  # of the chosen policy, on the validation set
        records.append(Record(f"{tag}/validation/{key}", number(key), unit))
    final = result["final"]
    for part, values in (
        ("test", final),
        ("paper_start", final.get("paper_start", {})),
        ("test_phases", final.get("test_phases", {})),
    ):
        for key, unit in TEST_FIGURES:
            if key in values:
                records.append(Record(f"{tag}/{part}/{key}", float_or_nan(values[key]), unit))
    for key in ("policies_screened", "neighbours_meeting_bar"):
        value = final.get("selection", {}).get(key)
        if value is not None:
            records.append(Record(f"{tag}/{key}", value, "policies"))
    if all(row.get(f"{phase}_s") is not None for phase in PHASES):
        total = result["since_launch"]  # launch to this evaluation
        loop = number("wall_time")  # the loop's start to this evaluation
        records.append(Record(f"{tag}/startup_s", total - loop, "s", total))
        for phase in PHASES:
            records.append(Record(f"{tag}/{phase}_s", number(f"{phase}_s"), "s", total))
    return records


# What each seed's records hold of the chosen policy's validation evaluation (its row of
# evaluations.csv) and of the final evaluation on the test set (eval/metrics.json).
VALIDATION_FIGURES = (
    ("success_rate", ""),
    ("arrival_time_median", "t"),
    ("energy_ratio_median", ""),
    ("angle_correlation_median", ""),
)
TEST_FIGURES = (*VALIDATION_FIGURES, ("meets_bar", "bool"))


def float_or_nan(value: Any) -> float:
    """A metric as a number: None (nothing arrived) as NaN, True/False as 1/0."""
    return math.nan if value is None else float(value)


def summary_records(results: list[dict[str, Any]]) -> list[Record]:
    """Median, min and max over the seeds (a seed that never met the bar counts as never)."""

    def at_solved(key: str) -> list[float]:
        return [float(r["row"][key]) if r["solved"] else math.inf for r in results]

    def finite(value: float) -> float:
        return value if math.isfinite(value) else math.nan

    records = []
    for name, values, unit in (
        ("seconds_to_solved", [r["seconds"] if r["solved"] else math.inf for r in results], "s"),
        ("frames_to_solved", at_solved("frames"), "frames"),
        ("updates_to_solved", at_solved("updates"), "updates"),
    ):
        for statistic in (statistics.median, min, max):
            label = statistic.__name__
            records.append(Record(f"train/{name}/{label}", finite(statistic(values)), unit))
    solved = sum(r["solved"] for r in results)
    records.append(Record("train/seeds_solved", solved, "seeds", len(results)))
    tested = sum(bool(r["final"].get("meets_bar")) for r in results)
    records.append(Record("train/seeds_meeting_bar_on_test", tested, "seeds", len(results)))
    return records


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench train", description=__doc__)
    parser.add_argument("--json", type=output_file, help="write the records to this file")
    parser.add_argument(
        "--seeds", type=seeds, default="0", help="seeds, e.g. 0-4 or 0,2,3 (default 0)"
    )
    parser.add_argument(
        "--budget", type=positive_seconds, default=1800, help="give up a seed after s"
    )
    parser.add_argument("--quick", action="store_true", help="a tiny training per seed")
    parser.add_argument(
        "--cold",
        action="store_true",
        help="no warm-up: the first seed compiles its update if the compile cache lacks it",
    )
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for migration.train")
    args = parser.parse_args(argv)
    overrides = [*QUICK_OVERRIDES, *args.overrides] if args.quick else args.overrides
    results = []
    records: list[Record] = []
    if not (args.cold or args.quick):  # --quick: an eager update, nothing to compile
        records.append(Record("train/warmup_s", warm_up(overrides, args.budget), "s"))
    for seed in parse_seeds(args.seeds):
        results.append(train_one(seed, overrides, args.budget))
        records += seed_records(results[-1])
        state = "met the bar" if results[-1]["solved"] else "never met the bar; its best:"
        print(f"seed {seed} {state} ({results[-1]['run_dir']})", flush=True)
    records += summary_records(results)
    print()
    emit(records, args.json, command_line("train", argv))


if __name__ == "__main__":
    main()
