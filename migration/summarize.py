"""Summary of a sweep: ``python -m migration.summarize <multirun dir>``.

Reads every job of a ``python -m migration.train -m ...`` sweep (its ``.hydra/overrides.yaml``,
``eval/metrics.json`` and ``evaluations.csv``) and writes into the sweep's folder:

- ``summary.csv``: a row per job: its swept values and seed, ``status`` (``ok``, or ``failed``
  for a job with no metrics: one that failed, was refused, is still running or never started),
  on its held-out test set (:mod:`migration.splits`) the success, arrival time, E_propel of the
  smart and the naive agent, energy ratio and angle correlations, and the frames and
  wall-clock in all and to the first validation that met the bar;
- ``summary_by_value.csv``: a row per swept value (the seeds pooled): the median and the
  interquartile mean (IQM) of the energy ratio over the seeds, each with a 95 % percentile
  bootstrap confidence interval (as rliable recommends for few runs), the mean success rate;
- ``summary.md``: both tables;
- ``Fig-sweep-trajectories.png``: a trajectory per swept value, coloured by |u_agent| (the
  paper's Fig-DG-variousA), from the seed of the median energy ratio;
- ``Fig-sweep-training.png``: the training returns of every job (100-episode means), coloured
  by the swept value (the paper's Fig-RB-training_withT for ``rb_temperature``);
- ``Fig-sweep-energy-ratio.png``: the energy ratio against the swept value, each seed and the
  IQM with its confidence interval;
- ``Fig-sweep-by-value.png``: the energy ratio, the arrival time (in free-fall times where the
  flow has a unit of its own, ``flow.units``: comparable across units) and the success against
  the swept value (``rb_units``);
- for a sweep of one key over two values (two arms, ``rb_temperature``),
  ``summary_difference.csv`` and a section of ``summary.md``: the difference of the arms' means
  over the seeds of the test success, the energy ratio and the training return at fixed frames,
  each with a 95 % percentile bootstrap interval, and whether it excludes zero.

The jobs expected are those Hydra's basic sweeper makes of ``multirun.yaml`` (the sweeper's
params and the command line), in folders ``<multirun dir>/<job number>`` (``hydra.sweep.subdir``
of conf/train.yaml), so a job that left no folder is listed too; a job is never dropped.

A sweep's folder is read as received input: a job whose ``metrics.json``, ``evaluations.csv``,
``failed.json`` or ``.hydra/overrides.yaml`` does not parse or holds what those files never hold
is listed as failed with a one-line note saying which and why, and the summary is written for
the others. Nothing read is resolved: a ``${...}`` in ``multirun.yaml`` or a job's
``overrides.yaml`` stays as written (the YAML is read as text), and a job's ``config.yaml`` is
read only through :func:`migration.persistence.stored_config`, for the trajectory figure.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import sys
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from tqdm import tqdm

from migration.atomic import write_text_atomic
from migration.cases import cases
from migration.checks import DamagedFileError, one_line
from migration.logs import read_episodes, read_evaluations
from migration.persistence import stored_config
from migration.run_folder import BEST, CHECKPOINTS, RunFolder
from migration.splits import TEST

METRIC_COLUMNS = (  # of each job's test set (eval/metrics.json)
    "success_rate",
    "arrival_time",
    "arrival_time_median",
    "E_propel_smart",
    "E_propel_naive",
    "energy_ratio",
    "energy_ratio_median",
    "angle_correlation",
    "angle_correlation_median",
    "angle_correlation_circular",
)
FINAL = "final"  # eval_dir(FINAL, FINAL): the evaluation folder of the final policy, eval/
BOOTSTRAP_SAMPLES = 2000
CONFIDENCE = 0.95


@dataclass
class Job:
    """One job of a sweep: its number, folder, overrides ``{key: value text}`` and results."""

    number: int
    folder: Path
    overrides: dict[str, str]
    metrics: dict[str, Any] | None = None
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    note: str = ""

    @property
    def ok(self) -> bool:
        return self.metrics is not None


# ------------------------------------------------------------------------------ reading
def _parse(overrides: list[str]) -> OrderedDict:
    """Hydra overrides ``key=value`` as ``{key: Override}``, the later of a key winning (as
    Hydra's sweeper takes the command line over ``hydra.sweeper.params``)."""
    parsed = OverridesParser.create().parse_overrides(list(overrides))
    return OrderedDict((o.key_or_group, o) for o in parsed)


def read_yaml(path: Path) -> Any:
    """A YAML file as plain data, nothing in it resolved (``${...}`` stays text); one that does
    not parse is a :class:`DamagedFileError` naming it."""
    try:
        return yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise DamagedFileError(f"{path} is damaged ({one_line(error)})") from None


def read_override_list(path: Path, where: str = "") -> list[str]:
    """A list of Hydra overrides ``key=value`` as written (``overrides.yaml``, or ``where`` in
    ``multirun.yaml``), each parsed by Hydra's parser; anything else is damaged."""
    data = read_yaml(path) if not where else where_in(read_yaml(path), path, where)
    if data is None:
        return []
    if not isinstance(data, list) or not all(isinstance(o, str) for o in data):
        raise DamagedFileError(f"{path} is damaged: {where or 'it'} is not a list of overrides")
    try:
        _parse(data)
    except HydraException as error:
        raise DamagedFileError(f"{path} is damaged ({one_line(error)})") from None
    return data


def where_in(data: Any, path: Path, where: str) -> Any:
    """``data[a][b]...`` for ``where`` ``a.b...``; None where a key is absent."""
    for key in where.split("."):
        if data is None:
            return None
        if not isinstance(data, dict):
            raise DamagedFileError(f"{path} is damaged: no mapping above {where}")
        data = data.get(key)
    return data


def expected_jobs(sweep_dir: Path) -> tuple[list[dict[str, str]], list[str]]:
    """The jobs' overrides ``[{key: value text}]`` in job order and the swept keys, as Hydra's
    basic sweeper made them of ``multirun.yaml``; none where there is no ``multirun.yaml``.
    A ``multirun.yaml`` that does not parse is a :class:`DamagedFileError`."""
    path = sweep_dir / "multirun.yaml"
    if not path.is_file():
        return [], []
    params = where_in(read_yaml(path), path, "hydra.sweeper.params") or {}
    if not isinstance(params, dict):
        raise DamagedFileError(f"{path} is damaged: hydra.sweeper.params is not a mapping")
    arguments = [f"{k}={_text(v)}" for k, v in params.items()]
    arguments += read_override_list(path, "hydra.overrides.task")
    try:
        swept = [key for key, o in _parse(arguments).items() if o.is_sweep_override()]
        batches = BasicSweeper.split_arguments(
            OverridesParser.create().parse_overrides(arguments), None
        )
    except HydraException as error:
        raise DamagedFileError(f"{path} is damaged ({one_line(error)})") from None
    jobs = [
        {key.lstrip("+"): value for key, value in (o.split("=", 1) for o in job)}
        for batch in batches
        for job in batch
    ]
    return jobs, swept


def _text(value: Any) -> str:
    """A sweeper parameter's YAML value as the override text Hydra read it from."""
    if isinstance(value, bool):
        return str(value).lower()
    return "null" if value is None else str(value)


def read_metrics(path: Path) -> dict[str, Any]:
    """``eval/metrics.json``: a mapping with a ``success_rate`` in [0, 1], each metric of
    :data:`METRIC_COLUMNS` it has a finite number or null, its ``checkpoint`` (where it has one)
    one of the run's; anything else is a :class:`DamagedFileError`."""
    metrics = read_json(path)
    if not isinstance(metrics, dict):
        raise DamagedFileError(f"{path} is damaged: not a mapping of metrics")
    if "success_rate" not in metrics:
        raise DamagedFileError(f"{path} is damaged: it has no success_rate")
    for key in METRIC_COLUMNS:
        value = metrics.get(key)
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not (value is None or number) or (key == "success_rate" and value is None):
            raise DamagedFileError(f"{path} is damaged: {key}={value!r} is not a number")
    if not 0 <= metrics["success_rate"] <= 1:
        rate = metrics["success_rate"]
        raise DamagedFileError(f"{path} is damaged: success_rate={rate!r} is not a share")
    checkpoint = metrics.get("checkpoint", BEST)
    if checkpoint not in CHECKPOINTS:
        raise DamagedFileError(
            f"{path} is damaged: checkpoint={checkpoint!r} is not one of {list(CHECKPOINTS)}"
        )
    return metrics


def read_failed(path: Path) -> str:
    """The one-line reason a job's ``failed.json`` gives (its ``error``)."""
    failed = read_json(path)
    error = failed.get("error") if isinstance(failed, dict) else None
    if not isinstance(error, str):
        raise DamagedFileError(f"{path} is damaged: no error message")
    return error.strip().splitlines()[0][:300] if error.strip() else "failed"


def read_json(path: Path) -> Any:
    """A JSON file; one that does not parse, or holds NaN or an infinity, is damaged."""

    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not a number JSON holds")

    try:
        return json.loads(path.read_text(), parse_constant=refuse)
    except (ValueError, UnicodeDecodeError) as error:
        raise DamagedFileError(f"{path} is damaged ({one_line(error)})") from None


def read_job(number: int, folder: Path, overrides: dict[str, str]) -> Job:
    """A job's results: ``eval/metrics.json`` and ``evaluations.csv``; its own
    ``.hydra/overrides.yaml`` where it has one. A file of these that is damaged makes the job
    a failed one, its note naming the file and why."""
    job = Job(number, folder, overrides)
    run = RunFolder(folder)
    metrics = run.metrics_json(run.eval_dir(FINAL, FINAL))  # eval/: of the policy training ended on
    if not folder.is_dir():
        job.note = "no job folder"
        return job
    try:
        own = folder / ".hydra" / "overrides.yaml"
        if own.is_file():
            parsed = _parse(read_override_list(own))
            sweeps = [o.input_line for o in parsed.values() if o.is_sweep_override()]
            if sweeps:
                raise DamagedFileError(
                    f"{own} is damaged: a job's overrides hold no sweep {sweeps}"
                )
            job.overrides = {  # each value as written, as multirun.yaml's (expected_jobs)
                key.lstrip("+"): o.input_line.partition("=")[2] for key, o in parsed.items()
            }
        if metrics.is_file():
            job.metrics = read_metrics(metrics)
        elif run.failed_json.is_file():
            job.note = read_failed(run.failed_json)
        else:
            job.note = f"no {metrics.relative_to(folder)}"
        job.evaluations = read_evaluations(run.evaluations_csv)
        for row in job.evaluations:
            for key in ("frames", "wall_time"):
                if row.get(key) is not None and not math.isfinite(row[key]):
                    raise DamagedFileError(f"{run.evaluations_csv} is damaged: {key} not finite")
    except DamagedFileError as error:
        job.metrics, job.evaluations = None, []
        job.note = one_line_note(str(error), folder)
    return job


def one_line_note(message: str, folder: Path) -> str:
    """``message`` on one line, its paths relative to the job's ``folder``."""
    text = " ".join(message.split()).replace(f"{folder}/", "")
    return text[:300]


def read_sweep(sweep_dir: str | Path) -> tuple[list[Job], list[str]]:
    """Every job of a sweep, expected or found, in job order, and the swept keys (seed last)."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"{sweep_dir} is not a folder")
    expected, swept = expected_jobs(sweep_dir)
    found = {
        int(p.parent.parent.name): p.parent.parent
        for p in sweep_dir.glob("*/.hydra/overrides.yaml")
        if p.parent.parent.name.isdigit()
    }
    if not expected and not found:
        raise FileNotFoundError(f"{sweep_dir} holds no sweep: no multirun.yaml, no job folders")
    numbers = sorted(set(range(len(expected))) | set(found))
    jobs = [
        read_job(n, found.get(n, sweep_dir / str(n)), expected[n] if n < len(expected) else {})
        for n in numbers
    ]
    if not swept:  # no multirun.yaml: the keys whose values differ between the jobs
        keys = list(OrderedDict.fromkeys(k for job in jobs for k in job.overrides))
        swept = [k for k in keys if len({job.overrides.get(k) for job in jobs}) > 1]
    swept = [k.lstrip("+") for k in swept if k.lstrip("+") != "seed"] + ["seed"]
    return jobs, swept


# ------------------------------------------------------------------------------ statistics
def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle half, cutting ``int(n / 4)`` values from each
    end along ``axis`` (``scipy.stats.trim_mean(values, 0.25)``, rliable's IQM)."""
    values = np.sort(np.asarray(values, dtype=float), axis=axis)
    n = values.shape[axis]
    cut = int(0.25 * n)
    return np.take(values, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def bootstrap_ci(
    values: np.ndarray, statistic, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval (:data:`CONFIDENCE`) of ``statistic`` over
    ``values`` ``[n]``: ``samples`` resamples with replacement, from a generator seeded with
    ``seed`` (the same interval every time)."""
    rng = np.random.default_rng(seed)
    return _percentiles(statistic(_resampled(values, samples, rng), axis=-1))


def bootstrap_difference_ci(
    first: np.ndarray,
    second: np.ndarray,
    statistic=np.mean,
    samples: int = BOOTSTRAP_SAMPLES,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval (:data:`CONFIDENCE`) of ``statistic(second) -
    statistic(first)``, two independent groups (the seeds of two arms) each resampled with
    replacement within itself, from one generator seeded with ``seed``."""
    rng = np.random.default_rng(seed)
    a = statistic(_resampled(first, samples, rng), axis=-1)  # [B]
    b = statistic(_resampled(second, samples, rng), axis=-1)
    return _percentiles(b - a)


def _resampled(values: np.ndarray, samples: int, rng: np.random.Generator) -> np.ndarray:
    """``samples`` resamples ``[B, n]`` of ``values`` ``[n]``, with replacement."""
    values = np.asarray(values, dtype=float)
    return values[rng.integers(0, len(values), size=(samples, len(values)))]


def _percentiles(stats: np.ndarray) -> tuple[float, float]:
    """The central :data:`CONFIDENCE` interval of bootstrap statistics ``[B]``."""
    tail = 100 * (1 - CONFIDENCE) / 2
    low, high = np.percentile(stats, [tail, 100 - tail])
    return float(low), float(high)


# ------------------------------------------------------------------------------ tables
def first_solved(evaluations: list[dict[str, Any]]) -> dict[str, Any] | None:
    return next((row for row in evaluations if row.get("solved")), None)


def job_row(job: Job, swept: list[str]) -> dict[str, Any]:
    metrics = job.metrics or {}
    solved = first_solved(job.evaluations)
    last = job.evaluations[-1] if job.evaluations else {}
    return {
        "job": job.number,
        "status": "ok" if job.ok else "failed",
        **{key: job.overrides.get(key, "") for key in swept},
        **{key: metrics.get(key) for key in METRIC_COLUMNS},
        "time_unit_free_fall": free_fall_time(metrics, 1.0),
        "arrival_time_median_free_fall": free_fall_time(
            metrics, metrics.get("arrival_time_median")
        ),
        "frames": last.get("frames"),
        "wall_time": last.get("wall_time"),
        "frames_to_solved": solved and solved.get("frames"),
        "wall_time_to_solved": solved and solved.get("wall_time"),
        "note": job.note,
    }


def free_fall_time(metrics: dict[str, Any], time: float | None) -> float | None:
    """``time`` (the agent's unit) in the flow's own time unit, where the job's flow (its
    ``metrics["flow"]``) reads the agent's in another (``velocity_scale``, ``flow.units`` of
    the recorded convection: a time unit of ``k`` free-fall times); None elsewhere."""
    flow = metrics.get("flow")
    case = cases().get(flow.get("name")) if isinstance(flow, dict) else None
    if time is None or case is None or not hasattr(case.schema, "velocity_scale"):
        return None
    names = {f.name for f in dataclasses.fields(case.schema)}
    try:
        scale = case.schema(**{k: v for k, v in flow.items() if k in names}).velocity_scale
    except (TypeError, ValueError):
        return None
    return float(time * scale)


def value_of(text: str) -> Any:
    """An override's value text as Hydra reads it (``0.05`` a float, ``true`` a bool)."""
    return OverridesParser.create().parse_override(f"k={text}").value()


def numeric_values(groups: list[dict[str, Any]], keys: list[str]) -> list:
    """The groups' values of a single swept key as numbers, where they all are; else Nones."""
    if len(keys) != 1:
        return [None] * len(groups)
    values = [value_of(g[keys[0]]) if g[keys[0]] != "" else None for g in groups]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    return values if numeric else [None] * len(groups)


def training_curves(jobs: list[Job], rows: list[dict[str, Any]], keys: list[str]) -> dict:
    """The training episodes (``logs.read_episodes``) of every job that logged any, by
    combination of the swept ``keys``."""
    curves: dict[str, list] = {}
    for row, job in zip(rows, jobs, strict=True):
        episodes_csv = RunFolder(job.folder).episodes_csv
        if episodes_csv.is_file():
            label = ", ".join(f"{k}={row[k]}" for k in keys) or "all"
            try:
                curves.setdefault(label, []).append(read_episodes(episodes_csv))
            except DamagedFileError as error:
                warn(job, "no training curve", error)
    return curves


def warn(job: Job, what: str, error: BaseException) -> None:
    """One line on stderr: a figure leaves out ``job``, and why."""
    tqdm.write(f"warning: job {job.number}: {what} ({one_line(error)})", file=sys.stderr)


def group_rows(rows: list[dict[str, Any]], keys: list[str]) -> list[dict[str, Any]]:
    """A row per combination of the swept ``keys`` (the seeds pooled), in sorted order."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)

    def order(item):
        return tuple(_sortable(value_of(v)) if v != "" else (2, "") for v in item[0])

    aggregated = []
    for values, members in sorted(groups.items(), key=order):
        row = {**dict(zip(keys, values, strict=True)), "jobs": len(members)}
        row["failed"] = sum(r["status"] == "failed" for r in members)
        ok = [r for r in members if r["status"] == "ok"]
        row["with_energy_ratio"] = sum(r["energy_ratio_median"] is not None for r in ok)
        for prefix, column, statistics in GROUP_STATISTICS:
            present = np.array([r[column] for r in ok if r[column] is not None], dtype=float)
            for name, statistic in statistics:
                has = len(present) > 0
                row[f"{prefix}_{name}"] = float(statistic(present)) if has else None
                low, high = bootstrap_ci(present, statistic) if has else (None, None)
                row[f"{prefix}_{name}_ci_low"], row[f"{prefix}_{name}_ci_high"] = low, high
        aggregated.append(row)
    return aggregated


# The statistics over the seeds of a swept value: (column prefix, job column, statistics); each
# with its bootstrap interval. The energy ratio and arrival time are each job's median over its
# test releases, of those that arrived.
GROUP_STATISTICS = (
    ("success_rate", "success_rate", (("mean", np.mean),)),
    ("energy_ratio", "energy_ratio_median", (("median", np.median), ("iqm", iqm))),
    ("arrival_time", "arrival_time_median", (("iqm", iqm),)),
    ("arrival_time_free_fall", "arrival_time_median_free_fall", (("iqm", iqm),)),
)


RETURN_WINDOW = 100  # episodes in the training return at a frame, as Fig-sweep-training's mean
RETURN_FRACTIONS = (0.25, 0.5, 1.0)  # the fixed frames: of the shortest job's training


def arm_differences(jobs: list[Job], rows: list[dict[str, Any]], keys: list[str]) -> list[dict]:
    """For a sweep of one key over two values (two arms), a row per metric: each arm's mean
    over its seeds, the difference (second arm less first, in sorted order) and its percentile
    bootstrap interval (:func:`bootstrap_difference_ci`); none for any other sweep.

    The metrics: the test success, the energy ratio (each job's median; jobs where none
    arrived left out), and the training return (the mean of the last :data:`RETURN_WINDOW`
    episodes released at the task's start, all episodes where none was) at fixed frames, the
    :data:`RETURN_FRACTIONS` of the frames the shortest job trained for."""
    if len(keys) != 1:
        return []
    key = keys[0]
    arms = sorted({r[key] for r in rows if r[key] != ""}, key=lambda v: _sortable(value_of(v)))
    if len(arms) != 2:
        return []
    done = [(r, job) for r, job in zip(rows, jobs, strict=True) if job.ok]
    metrics = {"success_rate": {}, "energy_ratio_median": {}}
    for row, _ in done:
        for column, values in metrics.items():
            if row[column] is not None:
                values.setdefault(row[key], []).append(row[column])
    episodes = {}
    for row, job in done:
        episodes_csv = RunFolder(job.folder).episodes_csv
        if episodes_csv.is_file():
            try:
                episodes[job.number] = (row[key], read_episodes(episodes_csv))
            except DamagedFileError as error:
                warn(job, "no training return", error)
    trained = [int(e["frame"][-1]) for _, e in episodes.values() if len(e["frame"])]
    for fraction in RETURN_FRACTIONS if trained else ():
        frame = int(fraction * min(trained))
        values = metrics.setdefault(f"return_at_{frame}_frames", {})
        for arm, e in episodes.values():
            value = training_return(e, frame)
            if value is not None:
                values.setdefault(arm, []).append(value)
    table = []
    for metric, values in metrics.items():
        first, second = (np.array(values.get(arm, []), dtype=float) for arm in arms)
        has = len(first) > 0 and len(second) > 0
        low, high = bootstrap_difference_ci(first, second) if has else (None, None)
        table.append(
            {
                "metric": metric,
                "first": f"{key}={arms[0]}",
                "first_mean": float(first.mean()) if len(first) else None,
                "first_seeds": len(first),
                "second": f"{key}={arms[1]}",
                "second_mean": float(second.mean()) if len(second) else None,
                "second_seeds": len(second),
                "difference": float(second.mean() - first.mean()) if has else None,
                "ci_low": low,
                "ci_high": high,
                "excludes_zero": None if not has else bool(low > 0 or high < 0),
            }
        )
    return table


def training_return(episodes: dict[str, np.ndarray], frame: int) -> float | None:
    """The mean return of the last :data:`RETURN_WINDOW` episodes that ended by ``frame``, of
    those released at the task's start (all episodes where none was); None if none had."""
    chosen = episodes["released_at_start"]
    chosen = chosen if chosen.any() else np.ones_like(chosen)
    returns = episodes["return"][chosen & (episodes["frame"] <= frame)]
    return float(returns[-RETURN_WINDOW:].mean()) if len(returns) else None


def difference_statements(table: list[dict[str, Any]]) -> str:
    """A line per metric of :func:`arm_differences`: the difference, its interval, whether it
    excludes zero."""
    lines = []
    for row in table:
        if row["difference"] is None:
            lines.append(f"- {row['metric']}: not measured in both arms")
            continue
        verdict = "excludes zero" if row["excludes_zero"] else "includes zero: no difference"
        lines.append(
            f"- {row['metric']}: {row['second']} less {row['first']} = {row['difference']:+.4g}, "
            f"{int(100 * CONFIDENCE)} % interval [{row['ci_low']:.4g}, {row['ci_high']:.4g}] "
            f"({verdict}; {row['first_seeds']} and {row['second_seeds']} seeds)"
        )
    return "\n".join(lines) + "\n"


def by_value_panels(rows: list[dict[str, Any]]) -> list[tuple[str, str, str]]:
    """The panels of Fig-sweep-by-value: ``(job column, group statistic, label)`` of the energy
    ratio, the arrival time (in free-fall times where every finished job's flow converts its
    time unit to them, ``time_unit_free_fall``) and the success."""
    ok = [r for r in rows if r["status"] == "ok"]
    if ok and all(r["time_unit_free_fall"] is not None for r in ok):  # whether or not they arrived
        arrival = ("arrival_time_median_free_fall", "arrival_time_free_fall_iqm", "free-fall times")
    else:
        arrival = ("arrival_time_median", "arrival_time_iqm", "the flow's time unit")
    return [
        ("energy_ratio_median", "energy_ratio_iqm", "E_propel smart / naive"),
        (arrival[0], arrival[1], f"arrival time ({arrival[2]})"),
        ("success_rate", "success_rate_mean", "success rate"),
    ]


def _sortable(value: Any) -> tuple:
    if isinstance(value, bool | int | float):
        return (0, float(value))
    return (1, str(value))


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else ""
    return str(value)


def _markdown_cell(value: Any) -> str:
    """A table cell: a ``|`` in a value (a received note or override) does not split it."""
    return _cell(value).replace("|", "\\|")


def csv_text(rows: list[dict[str, Any]]) -> str:
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(rows[0].keys() if rows else [])
    for row in rows:
        writer.writerow([_cell(v) for v in row.values()])
    return text.getvalue()


def markdown_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "(none)\n"
    header = list(rows[0])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_markdown_cell(row[k]) for k in header) + " |" for row in rows]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ figures
def trajectory_panels(jobs: list[Job], rows: list[dict[str, Any]], keys: list[str]) -> list:
    """A panel per combination of ``keys``: the best-return trajectory of its job with the
    median energy ratio (the first that finished, if none arrived), re-evaluated from its
    checkpoint; ``(title, flow, trajectory, start, goal)``."""
    from migration import build
    from migration.rollouts import evaluate_actor

    chosen = []
    for group in group_rows(rows, keys):
        members = [
            (r["energy_ratio_median"], job)
            for r, job in zip(rows, jobs, strict=True)
            if job.ok and all(r[k] == group[k] for k in keys)
        ]
        arrived = sorted((m for m in members if m[0] is not None), key=lambda m: m[0])
        if members:
            pick = arrived[(len(arrived) - 1) // 2] if arrived else members[0]
            chosen.append((", ".join(f"{k}={group[k]}" for k in keys) or "all", pick[1]))
    panels = []
    for title, job in tqdm(chosen, desc="trajectories", unit="job", leave=False):
        run = RunFolder(job.folder)
        try:  # a received job's config and checkpoint: refused, never used, where damaged
            cfg = stored_config(run)
            env = build.make_test_envs(cfg)[TEST]
            checkpoint = run.checkpoint(job.metrics.get("checkpoint", BEST))
            evaluation = evaluate_actor(env, build.load_policy(cfg, env, checkpoint))
        except (ValueError, RuntimeError, OSError) as error:
            warn(job, "no trajectory panel", error)
            continue
        smart = evaluation.smart[evaluation.best]
        title = f"{title} (seed {cfg.seed})"
        panels.append((title, evaluation.flow, smart, evaluation.start, evaluation.goal))
    return panels


def summarize(sweep_dir: str | Path, figures: bool = True) -> list[Path]:
    """Write the summary files of a sweep into its folder; return their paths."""
    sweep_dir = Path(sweep_dir)
    jobs, swept = read_sweep(sweep_dir)
    rows = [job_row(job, swept) for job in jobs]
    keys = [k for k in swept if k != "seed"]
    groups = group_rows(rows, keys)
    written = [
        write_text_atomic(sweep_dir / "summary.csv", csv_text(rows)),
        write_text_atomic(sweep_dir / "summary_by_value.csv", csv_text(groups)),
    ]
    failed = sum(r["status"] == "failed" for r in rows)
    markdown = (
        f"# Sweep {sweep_dir.name}\n\n{len(rows)} jobs, {failed} failed; swept: "
        f"{', '.join(swept)}.\n\n## Jobs\n\n{markdown_table(rows)}\n"
        f"## By value (seeds pooled; energy ratio: each job's median over its releases; "
        f"{int(100 * CONFIDENCE)} % percentile bootstrap intervals of {BOOTSTRAP_SAMPLES} "
        f"resamples)\n\n{markdown_table(groups)}"
    )
    differences = arm_differences(jobs, rows, keys)
    if differences:
        written.append(
            write_text_atomic(sweep_dir / "summary_difference.csv", csv_text(differences))
        )
        markdown += (
            f"\n## Difference between the arms (means over the seeds; "
            f"{int(100 * CONFIDENCE)} % percentile bootstrap intervals of {BOOTSTRAP_SAMPLES} "
            f"resamples, each arm resampled within itself)\n\n"
            f"{difference_statements(differences)}\n{markdown_table(differences)}"
        )
    written.append(write_text_atomic(sweep_dir / "summary.md", markdown))
    if figures and any(job.ok for job in jobs):
        from migration import plots

        drawn = {
            "Fig-sweep-trajectories": plots.figure_trajectory_grid(
                trajectory_panels(jobs, rows, keys)
            ),
            "Fig-sweep-energy-ratio": plots.figure_sweep_energy_ratio(
                rows, groups, keys, numeric_values(groups, keys)
            ),
            "Fig-sweep-by-value": plots.figure_sweep_by_value(
                rows, groups, keys, numeric_values(groups, keys), by_value_panels(rows)
            ),
        }
        curves = training_curves(jobs, rows, keys)
        if curves:
            drawn["Fig-sweep-training"] = plots.figure_sweep_training(curves)
        written += plots.save_figures(sweep_dir, drawn)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m migration.summarize",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "sweep_dir", help="a sweep's folder (outputs/multirun/...), holding multirun.yaml"
    )
    parser.add_argument("--no-figures", action="store_true", help="the tables only")
    args = parser.parse_args(argv)
    try:
        written = summarize(args.sweep_dir, figures=not args.no_figures)
    except (FileNotFoundError, DamagedFileError) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    for path in written:
        print(path)


if __name__ == "__main__":
    main()
