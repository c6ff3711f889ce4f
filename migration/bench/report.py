"""``python -m migration.bench report [--records DIR] [--out FILE]``: the benchmarks page.

Writes ``docs/benchmarks.md`` (``--out``) from the record files in ``docs/records/``
(``--records``): ``<suite>.json`` for each suite, the list of records its ``--json`` writes
(:mod:`migration.bench.results`, the machine's first), and ``decisions.csv``, kept by hand
(``variant,effect,kept``: what was tried and whether it stayed). One table per suite, with
the machine and the command of its record file above it; a suite without a record file is
"not measured yet", with the command that measures it. The page is a function of the files'
contents alone (not of their folder's path), so the same records give the same bytes; it is
written atomically. A malformed file is refused in one line naming it, before anything is
written.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import textwrap
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from migration.atomic import write_text_atomic
from migration.bench.arguments import output_file
from migration.bench.results import COMMAND_PREFIX, COMMAND_UNIT, MACHINE_PREFIX

RECORDS = Path("docs/records")  # relative to the repository root, where the commands run
PAGE = Path("docs/benchmarks.md")
RECORD_KEYS = ("name", "value", "unit", "limit", "ratio")
DECISIONS = "decisions.csv"
DECISION_COLUMNS = ["variant", "effect", "kept"]
KEPT = ("yes", "no")


@dataclass(frozen=True)
class Suite:
    """A suite's section of the page: what it measures and the command that writes its file."""

    name: str  # as in python -m migration.bench <name>
    title: str
    measures: str  # a paragraph of Markdown
    arguments: str = ""  # beyond --json: the measurement the page shows

    @property
    def record_file(self) -> str:
        return f"{RECORDS}/{self.name}.json"

    @property
    def command(self) -> str:
        words = ["python -m migration.bench", self.name, self.arguments, "--json", self.record_file]
        return " ".join(word for word in words if word)


SUITES = (
    Suite(
        "env",
        "Environment throughput",
        "Agent-steps per second of the double gyre with the training task (exploring starts in "
        "space and time), uniformly random actions, one thread, for N agents stepped as one "
        "batched environment (about 2^17 / N steps a timing, 10 to 500). "
        "`env/raw_kernel/N=<n>` is the step's own arithmetic on plain tensors "
        "(`MigrationEnv.advance_state` and the release of the agents that ended, no tensordict, "
        "no specs); `env/rollout/N=<n>` is TorchRL's `env.rollout` and `env/collector/N=<n>` "
        "the training loop's `Collector`, both with the raw kernel's rate as their limit: their "
        "ratio is the share of a step left to the arithmetic. The training steps 128 agents.",
    ),
    Suite(
        "lbm",
        "Lattice Boltzmann step",
        "MLUPS of the Rayleigh-Benard D2Q9 + D2Q5 step on 512 x 256 nodes in float32: the "
        "solver's step compiled (`lbm_step_compiled_...`), the reference step compiled, the "
        "solver's step eager. Limit: the tightest bound (`tightest_bound_...`) of bandwidth "
        "(`dst.copy_(src)` on a state-sized buffer over the 112 B a node update moves) and "
        "arithmetic (`torch.mm`'s float32 rate over the FLOPs of a node update as written: its "
        "adds, subtracts, multiplies, divides). 1 GiB: a lattice beyond the caches. Best of 10 "
        "rounds, all cores unless `--threads`; `--runs N`: medians of N runs.",
    ),
    Suite(
        "sac",
        "SAC updates",
        "Updates per second of one SAC update (TorchRL's `SACLoss` with twin critics and "
        "automatic entropy, Adam, the target networks' `SoftUpdate.step`) on random replay "
        "batches shaped like the training's (observation 7, action 2), for 2 x 64 and the "
        "default 2 x 256 networks at the default batch of 256, on one thread and two. Modes: "
        "`eager` (plain Adam), `fused` (Adam's fused kernel, `agent.fused_adam`), `bf16` "
        "(`fused` under bfloat16 autocast, a reference only: see the decisions below) and "
        "`compiled` (the training's default update, `agent.compile`; `sac/compile_s/...` is "
        "its compile). Each figure is the median of 7 interleaved rounds of 20 updates. The "
        "limit is the rate the update's matrix products alone allow (`torch.mm`'s rate at "
        "`[batch, w] @ [w, w]` in the same run over the FLOPs of one update's products); the "
        "rest of an update is the loss's elementwise work, autograd and Python. "
        "`sac/replay/...` is a draw of one batch from 600 000 stored transitions, uniform and "
        "prioritized (with its priority update), in ms.",
        "--batches 256 --activations relu",
    ),
    Suite(
        "train",
        "Time to the bar",
        "Seconds from launching `python -m migration.train` with the defaults to the first "
        "evaluation whose policy meets the bar (`solved`) on the validation set, seeds 0-4 one "
        "after the other: that policy's frames, updates and `validation/...` figures, its final "
        "evaluation on the held-out test set (`test/...`, `paper_start/...`, `test_phases/...`; "
        "`meets_bar` 1 or 0), the policies screened before it and how many of its 20 nearest "
        "snapshots also met the bar (docs/evaluation.md). A warm-up of one batch first fills the "
        "compile cache (`train/warmup_s`; `--cold` leaves it out). Each seed's time splits into "
        "`startup_s` and the loop's phases, with the seed's total as their limit. A seed that "
        "never meets the bar is null, and so is the median once half of them are. Updates are "
        "the same in every run of a seed on a CPU with the same vector instructions and "
        "threads; the seconds are the machine's.",
        "--seeds 0-4",
    ),
    Suite(
        "peer",
        "Beside Stable-Baselines3",
        "Our default training and Stable-Baselines3's SAC (its defaults, our 2 x 256 networks "
        "and 10 000 random steps) side by side on `migration/DoubleGyre-v0`, a core and a thread "
        "each: seconds from launch and agent-steps to the first policy to meet the bar on the "
        "validation set, scored by our code; `ratio`: ours / SB3's, a bound if a side is null.",
        "--budget 1500",
    ),
)


class MalformedRecords(ValueError):
    """A record or decisions file the page cannot be made from; the message names it."""


def _reject_constant(text: str) -> None:
    raise ValueError(f"{text} is not JSON")


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def read_records(path: Path) -> list[dict]:
    """The records of ``path``, checked: a list of ``{"name", "value", "unit", "limit",
    "ratio"}``, the machine first, the command (if recorded) second, no name twice."""

    def refuse(reason: str) -> MalformedRecords:
        return MalformedRecords(f"{path} is not a record file: {reason}")

    try:
        records = json.loads(path.read_text(encoding="utf-8"), parse_constant=_reject_constant)
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise refuse(str(error).splitlines()[0] if str(error) else type(error).__name__) from None
    if not isinstance(records, list) or not records:
        raise refuse("not a non-empty JSON list")
    names = set()
    for index, record in enumerate(records):
        where = f"record {index}"
        if not isinstance(record, dict) or sorted(record) != sorted(RECORD_KEYS):
            raise refuse(f"{where} is not an object of the keys {', '.join(RECORD_KEYS)}")
        name, unit = record["name"], record["unit"]
        if not isinstance(name, str) or not name.strip() or "\n" in name:
            raise refuse(f"{where} has no name")
        if not isinstance(unit, str) or "\n" in unit:
            raise refuse(f"{where} ({name}) has no unit")
        for key in ("value", "limit", "ratio"):
            if record[key] is not None and not _is_number(record[key]):
                raise refuse(f"{where} ({name}): {key} is neither a finite number nor null")
        if name in names:
            raise refuse(f"{name} twice")
        names.add(name)
        if name.startswith(COMMAND_PREFIX) and (
            index != 1 or unit != COMMAND_UNIT or record["value"] is None
        ):
            raise refuse(f"{where}: the command must be the second record, at a unix time")
    machine = records[0]
    if not (
        machine["name"].startswith(MACHINE_PREFIX)
        and machine["unit"] == "cores"
        and _is_number(machine["value"])
    ):
        raise refuse("its first record does not name the machine (machine/..., in cores)")
    return records


def read_decisions(path: Path) -> list[dict[str, str]]:
    """The rows of the hand-kept decisions file: ``variant,effect,kept`` (kept: yes or no)."""

    def refuse(reason: str) -> MalformedRecords:
        return MalformedRecords(f"{path} is not a decisions file: {reason}")

    try:
        text = path.read_text(encoding="utf-8")
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise refuse(str(error) or type(error).__name__) from None
    if not rows or rows[0] != DECISION_COLUMNS:
        raise refuse(f"its header is not {','.join(DECISION_COLUMNS)}")
    decisions = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(DECISION_COLUMNS):
            raise refuse(f"line {line} has {len(row)} fields, not {len(DECISION_COLUMNS)}")
        decision = dict(zip(DECISION_COLUMNS, row, strict=True))
        if not decision["variant"].strip() or not decision["effect"].strip():
            raise refuse(f"line {line} has an empty variant or effect")
        if decision["kept"] not in KEPT:
            raise refuse(f"line {line}: kept is {decision['kept']!r}, not yes or no")
        if any("\n" in cell for cell in row):
            raise refuse(f"line {line} spans lines")
        decisions.append(decision)
    return decisions


def figure(value: float | None) -> str:
    """A figure as the page writes it: thousands grouped by spaces, else 4 significant digits;
    a figure not measured (null) as an em dash."""
    if value is None:
        return "—"
    if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e15):
        return f"{value:.3e}"
    if abs(value) >= 1000 or float(value).is_integer():
        return f"{round(value):,}".replace(",", " ")
    return f"{value:.4g}"


def paragraph(text: str) -> list[str]:
    """``text`` wrapped as the hand-written docs are (96 columns; a code span may wrap)."""
    return textwrap.wrap(text, width=96, break_long_words=False, break_on_hyphens=False)


def cell(text: str) -> str:
    return text.replace("|", "\\|")


def suite_section(suite: Suite, records: list[dict] | None) -> list[str]:
    lines = [f"## {suite.title}", "", *paragraph(suite.measures), ""]
    if records is None:
        return [*lines, f"Not measured yet: `{suite.command}`.", ""]
    machine = records[0]["name"].removeprefix(MACHINE_PREFIX)
    cores = figure(records[0]["value"])
    command = records[1] if records[1:] and records[1]["name"].startswith(COMMAND_PREFIX) else None
    if command:
        day = datetime.fromtimestamp(command["value"], timezone.utc).strftime("%Y-%m-%d")
        measured = f"on {day} (UTC) by `{command['name'].removeprefix(COMMAND_PREFIX)}`"
    else:
        measured = "by a command its file does not record"
    lines += [
        f"Machine: {cell(machine)}, {cores} cores; measured {measured}.",
        "",
        "| record | value | unit | limit | ratio |",
        "|---|---|---|---|---|",
    ]
    for record in records[2 if command else 1 :]:
        limit = "" if record["limit"] is None else figure(record["limit"])
        ratio = "" if record["ratio"] is None else f"{record['ratio']:.2f}"
        lines.append(
            f"| `{cell(record['name'])}` | {figure(record['value'])} | {cell(record['unit'])} "
            f"| {limit} | {ratio} |"
        )
    return [*lines, ""]


INTRO = """\
# Benchmarks

Generated by `python -m migration.bench report` from the record files in `docs/records/`: do
not edit this page by hand. Run a suite to change its records, or edit the decisions in
`docs/records/decisions.csv`, and generate the page again; `tests/bench/test_report.py` fails
while the page differs from what its records give.

The suites are run by hand (the tests run each only in its `--quick` form and time nothing).
A suite prints its figures and, with `--json FILE`, writes them as a list of records
`{"name", "value", "unit", "limit", "ratio"}`:

- `limit` is a ceiling the same run measured for the figure, and `ratio = value / limit` the
  share of it reached: the raw kernel's rate for the environment, the bandwidth bound for the
  LBM step, the matrix products' rate for a SAC update, a seed's whole time for a phase of it;
- a figure the run could not measure (a seed that never met the bar) is null, written —;
- the first record names the machine (its CPU model, the vector instructions torch uses and
  the torch version; its value the usable cores), the second the command that ran the suite
  (its value the time it finished): both are given above each table.

A figure means something beside the others of its table. The same code runs at other speeds
on another machine and, on a shared one, from hour to hour; a compiled update rounds by the
CPU's vector instructions, so even the updates to the bar are the machine's. Each suite
measures the variants it compares in interleaved rounds or side by side, so that a neighbour's
burst slows them alike; run the suites with nothing else running. To measure again, run the
command given above each table from the repository root (a suite not measured yet names its
own), then `python -m migration.bench report`.
"""

DECISIONS_INTRO = """\
## Decisions

What was tried to meet the bar in fewer updates or with cheaper ones, and what became of it
(`docs/records/decisions.csv`, kept by hand). Updates to the bar are one seed's training: a
change that computes the same update up to float rounding still sends each seed down another
path, so a variant is judged on several seeds against the default of its time on the same
seeds. A row measured on the earlier Xeon 2-core machine (AVX-512, AMX) says so; the others
were measured on the 2-core AMD EPYC (AVX2). "Not by N" is a seed that had not met the bar
after N updates.
"""


def render(records_dir: Path) -> str:
    """The page, from the files in ``records_dir``; refuses a malformed one."""
    if not records_dir.is_dir():
        raise MalformedRecords(f"{records_dir} is not a folder of record files")
    lines = INTRO.splitlines()
    lines.append("")
    for suite in SUITES:
        path = records_dir / f"{suite.name}.json"
        lines += suite_section(suite, read_records(path) if path.exists() else None)
    lines += DECISIONS_INTRO.splitlines()
    lines.append("")
    path = records_dir / DECISIONS
    if path.exists():
        lines += ["| variant | effect | kept |", "|---|---|---|"]
        for row in read_decisions(path):
            lines.append(f"| {cell(row['variant'])} | {cell(row['effect'])} | {row['kept']} |")
    else:
        lines.append(f"None recorded yet (`{RECORDS}/{DECISIONS}`).")
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench report", description=__doc__)
    parser.add_argument(
        "--records", type=Path, default=RECORDS, help=f"the record files (default {RECORDS})"
    )
    parser.add_argument("--out", type=output_file, default=PAGE, help=f"the page (default {PAGE})")
    args = parser.parse_args(argv)
    try:
        page = render(args.records)
    except MalformedRecords as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    write_text_atomic(Path(args.out), page)
    print(f"wrote {args.out} ({page.count(chr(10))} lines)")


if __name__ == "__main__":
    main()
