"""The report of a reproduction (:mod:`migration.reproduce`): each claim of the paper beside ours.

A claim's row: the paper's value, quoted with its section or figure; ours on the held-out test
sets of the study's jobs, the median over the seeds of each job's value with its 95 % percentile
bootstrap interval over the seeds; the number of seeds; a verdict by the rule stated in the row:
``reproduced`` where the median over the seeds meets it, ``not reproduced`` where it does not,
``not comparable`` where the paper gives no value to meet (with the reason), ``no result`` where
no job of the study finished. The paper's figures follow, each as ours under the paper's name,
drawn by the jobs and sweeps themselves and copied at most :data:`FIGURE_BYTES` large.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from migration.atomic import write_text_atomic
from migration.checks import DamagedFileError, one_line
from migration.logs import read_episodes
from migration.run_folder import RunFolder
from migration.summarize import (
    BOOTSTRAP_SAMPLES,
    CONFIDENCE,
    Job,
    arm_differences,
    bootstrap_ci,
    job_row,
    read_sweep,
    value_of,
)

PAPER = "Xu, Wu & Xi, Phys. Fluids 34, 035117 (2022)"
FIGURE_BYTES = 300_000
ROUTE_SUCCESS = 0.9  # a swept value keeps the route: this share of test episodes arrive ...
ROUTE_ENERGY_RATIO = 0.5  # ... at a median energy ratio of at most this (half the naive's)
LEARNING_WINDOW = 100  # episodes of the running share of arrivals (the paper's 100-episode mean)


@dataclass
class Row:
    claim: str
    paper: str
    ours: str
    seeds: int
    verdict: str


# ------------------------------------------------------------------------------ the numbers
def per_seed(jobs: list[Job], value: Callable[[Job], float | None]) -> np.ndarray:
    """``value`` of every finished job that has one."""
    values = [value(job) for job in jobs if job.ok]
    return np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)


def metric(key: str) -> Callable[[Job], float | None]:
    return lambda job: job.metrics.get(key)


def total_energy_ratio(job: Job) -> float | None:
    smart, naive = job.metrics.get("E_total_smart"), job.metrics.get("E_total_naive")
    return smart / naive if smart is not None and naive else None


def frames_to_learn(job: Job) -> float | None:
    """The first training frame by which half of the last :data:`LEARNING_WINDOW` episodes
    arrived (Fig-DG-training's "more chances to reach the destination"); None if never."""
    path = RunFolder(job.folder).episodes_csv
    try:
        episodes = read_episodes(path)
    except (OSError, DamagedFileError):
        return None
    arrived = (episodes["outcome"] == "arrived").astype(float)
    if len(arrived) < LEARNING_WINDOW:
        return None
    share = np.convolve(arrived, np.ones(LEARNING_WINDOW) / LEARNING_WINDOW, mode="valid")
    reached = np.flatnonzero(share >= 0.5)
    return float(episodes["frame"][reached[0] + LEARNING_WINDOW - 1]) if len(reached) else None


def median_with_interval(values: np.ndarray, digits: int = 3) -> str:
    """The median of ``values`` and its bootstrap interval, to ``digits`` significant digits
    (numbers of 10 000 or more as whole numbers)."""
    if len(values) == 0:
        return "no result"
    low, high = bootstrap_ci(values, np.median)

    def number(v: float) -> str:
        return f"{v:,.0f}".replace(",", " ") if abs(v) >= 10_000 else f"{v:.{digits}g}"

    text = number(float(np.median(values)))
    return text if len(values) == 1 else f"{text} [{number(low)}, {number(high)}]"


def judged(met: bool, rule: str) -> str:
    """A verdict and the rule it applied (``reproduced (rule: …)``)."""
    return f"{'reproduced' if met else 'not reproduced'} (rule: {rule})"


def verdict(values: np.ndarray, meets: Callable[[float], bool], rule: str) -> str:
    if len(values) == 0:
        return "no result"
    return judged(meets(float(np.median(values))), rule)


def point_row(
    claim: str,
    paper: str,
    jobs: list[Job],
    value: Callable[[Job], float | None],
    meets: Callable[[float], bool] | None,
    rule: str,
    digits: int = 3,
) -> Row:
    """A claim on one number per seed; ``meets`` None: not comparable, ``rule`` says why."""
    values = per_seed(jobs, value)
    text = verdict(values, meets, rule) if meets else f"not comparable ({rule})"
    text = "no result" if len(values) == 0 else text
    return Row(claim, paper, median_with_interval(values, digits), len(values), text)


# ------------------------------------------------------------------------------ the sweeps
def by_value(jobs: list[Job], key: str) -> dict[Any, list[Job]]:
    groups: dict[Any, list[Job]] = {}
    for job in jobs:
        groups.setdefault(value_of(job.overrides.get(key, "")), []).append(job)
    return dict(sorted(groups.items(), key=lambda item: float(item[0])))


def keeps_route(jobs: list[Job]) -> tuple[bool, str]:
    """Whether the jobs of a swept value keep the route (mean success at least
    :data:`ROUTE_SUCCESS`, median energy ratio at most :data:`ROUTE_ENERGY_RATIO`), and the
    numbers in words."""
    success = per_seed(jobs, metric("success_rate"))
    ratio = per_seed(jobs, metric("energy_ratio_median"))
    if len(success) == 0:
        return False, "no result"
    mean_success = float(success.mean())
    median_ratio = float(np.median(ratio)) if len(ratio) else math.inf
    kept = mean_success >= ROUTE_SUCCESS and median_ratio <= ROUTE_ENERGY_RATIO
    if not len(ratio):
        return kept, f"success {mean_success:.2f}"
    words = f"success {mean_success:.2f}, ratio {median_ratio:.2f}"
    return kept, words + (": spends more than the naive agent" if median_ratio > 1 else "")


ROUTE_RULE = (
    f"keeps the route: at least {ROUTE_SUCCESS:.0%} of the test episodes arrive, at a median "
    f"energy ratio of at most {ROUTE_ENERGY_RATIO}"
)


def sweep_row(
    claim: str, paper: str, jobs: list[Job], key: str, symbol: str, values: list[float],
    expect_kept: bool,
) -> Row:  # fmt: skip
    """A claim that the swept ``values`` of ``key`` keep the route (``expect_kept``) or do not."""
    groups = {v: g for v, g in by_value(jobs, key).items() if any(_close(v, w) for w in values)}
    parts, met, missing = [], True, [w for w in values if not any(_close(v, w) for v in groups)]
    for value, group in groups.items():
        kept, words = keeps_route(group)
        if words == "no result":
            missing.append(value)
            continue
        parts.append(f"{symbol} = {value:g}: {'kept' if kept else 'not kept'} ({words})")
        met = met and kept == expect_kept
    parts += [f"{symbol} = {value:g}: no result" for value in missing]
    seeds = min((len(per_seed(g, metric("success_rate"))) for g in groups.values()), default=0)
    rule = "every value keeps the route" if expect_kept else "no value keeps the route"
    if missing or not values:
        return Row(claim, paper, "; ".join(parts) or "no result", seeds, "no result")
    return Row(claim, paper, "; ".join(parts), seeds, judged(met, rule))


def _close(a: float, b: float) -> bool:
    return math.isclose(float(a), float(b), rel_tol=1e-6)


# ------------------------------------------------------------------------------ the claims
def claims(studies: dict[str, list[Job]]) -> list[Row]:
    """A row per claim of the paper (module docstring); ``studies``: each study's jobs."""
    dg, rb = studies["double_gyre"], studies["rayleigh_benard"]
    rows = [
        point_row(
            "Double gyre: energy ratio E_smart / E_naive",
            "under 1/5 (Sec. III, Fig-DG-energy-compare: 'almost one-fifth'; Sec. V)",
            dg, metric("energy_ratio_median"), lambda v: v < 0.2, "median under 0.2",
        ),
        point_row(
            "Double gyre: total kinetic energy, smart / naive",
            "more than 2 (Sec. III, Fig-DG-energy-compare b: 'more than twice')",
            dg, total_energy_ratio, lambda v: v > 2, "median over 2",
        ),
        point_row(
            "Double gyre: angle correlation C(θ_propel, θ_fluid)",
            "0.60 (Sec. III)",
            dg, metric("angle_correlation_median"), lambda v: abs(v - 0.60) <= 0.1,
            "median within 0.1 of 0.60",
        ),
        point_row(
            "Double gyre: arrival time",
            "not stated; Fig-DG_trajectory's last panel is at t = 8.2",
            dg, metric("arrival_time_median"), None, "the paper gives no arrival time",
        ),
        point_row(
            "Double gyre: samples to learn (frames until half the last 100 training episodes "
            "arrive)",
            "50 000-100 000 time steps (Sec. III, Fig-DG-training: 'more chances to reach the "
            "destination')",
            dg, frames_to_learn, lambda v: v <= 100_000, "median at most 100 000",
        ),
        point_row(
            "Double gyre: optimality gap E_smart / E_optimal (the least energy by the same "
            "arrival time)",
            "none (ours only)",
            dg, metric("optimality_gap"), None, "the paper has no bound",
        ),
        sweep_row(
            "Sweep over A: small changes keep the route",
            "A = 0.08, 0.12: 'minor differences' (Sec. III, Fig-DG-variousA c, d)",
            studies["vary_A"], "flow.A", "A", [0.08, 0.12], True,
        ),
        sweep_row(
            "Sweep over A: a weak flow leaves the agent to its own propulsion",
            "A = 0.01, 0.05: 'slowly approaches the destination or even cannot reach' "
            "(Fig-DG-variousA a, b)",
            studies["vary_A"], "flow.A", "A", [0.01, 0.05], False,
        ),
        sweep_row(
            "Sweep over A: a strong flow carries the agent off",
            "A = 0.2, 1.0: 'may miss the destination or even drift out' (Fig-DG-variousA e, f)",
            studies["vary_A"], "flow.A", "A", [0.2, 1.0], False,
        ),
        sweep_row(
            "Sweep over ε: the route is robust",
            "0.025 ≤ ε ≤ 2.5: 'minor differences' (Sec. III)",
            studies["vary_epsilon"], "flow.eps", "ε", swept(studies["vary_epsilon"], "flow.eps"),
            True,
        ),
        sweep_row(
            "Sweep over ω: the route is robust",
            "0.2π/10 ≤ ω ≤ 2π: 'minor differences' (Sec. III)",
            studies["vary_omega"], "flow.omega", "ω",
            swept(studies["vary_omega"], "flow.omega"), True,
        ),
        point_row(
            "Random origins and destinations: share of arrived pairs where the smart agent "
            "spends less than the naive one",
            "'far less energy' in the pairs shown (Sec. III, Fig-traj_and_ecompare)",
            studies["random_pairs"], metric("smart_cheaper_share"), lambda v: v >= 0.9,
            "median at least 0.9",
        ),
        point_row(
            "Random origins and destinations: median energy ratio over the pairs",
            "'far less' than the naive agent (Fig-traj_and_ecompare d-f)",
            studies["random_pairs"], metric("energy_ratio_median"), lambda v: v < 0.5,
            "median under 0.5",
        ),
        point_row(
            "Random origins and destinations: share of pairs arrived",
            "100 experiments, all shown arrive (Sec. III)",
            studies["random_pairs"], metric("success_rate"), None,
            "the paper gives no share",
        ),
        point_row(
            "Rayleigh–Bénard: energy ratio E_smart / E_naive",
            "about 1/3 (Sec. IV: 'almost one-third'; Sec. V: 'less than one-third')",
            rb, metric("energy_ratio_median"), lambda v: v <= 0.42,
            "median at most 0.42: one third, +25 %",
        ),
        point_row(
            "Rayleigh–Bénard: total kinetic energy, smart / naive",
            "3 (Sec. IV, Fig-RB-energy-compare b: 'triple')",
            rb, total_energy_ratio, lambda v: 2.25 <= v <= 3.75, "median within 25 % of 3",
        ),
        point_row(
            "Rayleigh–Bénard: angle correlation C(θ_propel, θ_fluid)",
            "0.59 (Sec. IV)",
            rb, metric("angle_correlation_median"), lambda v: abs(v - 0.59) <= 0.1,
            "median within 0.1 of 0.59",
        ),
        point_row(
            "Rayleigh–Bénard: arrival time",
            "about 65 (Fig-RB_trajectory d, at the goal's height)",
            rb, metric("arrival_time_median"), lambda v: abs(v - 65) <= 16.25,
            "median within 25 % of 65",
        ),
        point_row(
            "Rayleigh–Bénard: optimality gap E_smart / E_optimal",
            "none (ours only)",
            rb, metric("optimality_gap"), None, "the paper has no bound",
        ),
        *temperature_rows(studies["rb_temperature"]),
    ]  # fmt: skip
    return rows


def swept(jobs: list[Job], key: str) -> list[float]:
    return [float(v) for v in by_value(jobs, key)] if jobs else []


def temperature_rows(jobs: list[Job]) -> list[Row]:
    """The temperature study's two claims, from the difference of its arms (with temperature
    less without: :func:`migration.summarize.arm_differences`)."""
    paper_training = "improves the training returns (Sec. IV, Fig-RB-training_withT)"
    paper_policy = "'only slightly changes the optimized policy' and its energy (Sec. IV, V)"
    seeds = {}
    for job in jobs:
        if job.ok:
            arm = job.overrides.get("env.observe_temperature", "")
            seeds[arm] = seeds.get(arm, 0) + 1
    n = min(seeds.values(), default=0)
    rows = [job_row(job, ["env.observe_temperature", "seed"]) for job in jobs]
    try:
        table = arm_differences(jobs, rows, ["env.observe_temperature"]) if n else []
    except (DamagedFileError, ValueError) as error:
        table = []
        print(f"warning: rb_temperature: no difference of the arms ({one_line(error)})")
    returns = [r for r in table if str(r.get("metric", "")).startswith("return")]
    energy = [r for r in table if r.get("metric") == "energy_ratio_median"]
    return [
        difference_row(
            "Temperature observed: training return",
            paper_training,
            returns,
            n,
            lambda rows: (
                any(r["ci_low"] > 0 for r in rows) and all(r["ci_high"] >= 0 for r in rows)
            ),
            "an interval lies above 0 and none below, at the fixed frames",
        ),
        difference_row(
            "Temperature observed: energy ratio",
            paper_policy,
            energy,
            n,
            lambda rows: all(r["ci_low"] <= 0 <= r["ci_high"] for r in rows),
            "the interval holds 0",
        ),
    ]


def difference_row(
    claim: str,
    paper: str,
    rows: list[dict[str, Any]],
    seeds: int,
    meets: Callable[[list[dict[str, Any]]], bool],
    rule: str,
) -> Row:
    """A claim on the difference of the two arms, with temperature less without (``rows`` of
    ``arm_differences``: one metric, or the training return at each of its fixed frames)."""
    rows = [r for r in rows if r["difference"] is not None]
    if not rows:
        return Row(claim, paper, "no result", seeds, "no result")

    def text(row: dict[str, Any]) -> str:
        at = row["metric"].removeprefix("return_at_").removesuffix("_frames")
        where = f"at {int(at):,} frames: ".replace(",", " ") if at.isdigit() else ""
        return f"{where}{row['difference']:+.3g} [{row['ci_low']:+.3g}, {row['ci_high']:+.3g}]"

    ours = "; ".join(text(r) for r in rows) + " (with less without)"
    return Row(claim, paper, ours, seeds, judged(meets(rows), rule))


# ------------------------------------------------------------------------------ the figures
# The paper's figures, each drawn by a study: (name, study, file: in the job of the median
# energy ratio's eval/ folder, or "sweep:" a figure of the study's summary), and what it shows.
FIGURES = (
    ("Fig-DG_trajectory", "double_gyre", "Fig-DG_trajectory", "the smart agent's route"),
    ("Fig-DG-trajectory-compare", "double_gyre", "Fig-DG-trajectory-compare", "naive and smart"),
    ("Fig-DG-energy-compare", "double_gyre", "Fig-DG-energy-compare", "E_propel and E_total"),
    ("Fig-DG-variousA", "vary_A", "sweep:Fig-sweep-trajectories", "a route per A"),
    ("Fig-DG-training", "double_gyre", "Fig-DG-training", "the training returns"),
    ("Fig-traj_and_ecompare", "random_pairs", "Fig-traj_and_ecompare", "three pairs"),
    ("Fig-RB_trajectory", "rayleigh_benard", "Fig-RB_trajectory", "the smart agent's route"),
    ("Fig-RB_trajectory-compare", "rayleigh_benard", "Fig-RB_trajectory-compare", "naive, smart"),
    ("Fig-RB-energy-compare", "rayleigh_benard", "Fig-RB-energy-compare", "E_propel, E_total"),
    ("Fig-RB-training", "rayleigh_benard", "Fig-RB-training", "the training returns"),
    ("Fig-RB-training_withT", "rb_temperature", "sweep:Fig-sweep-training", "without and with T"),
    (
        "Fig-DG_trajectory_with_prop_velocity",
        "double_gyre",
        "Fig-DG_trajectory_with_prop_velocity",
        "the propulsion along the route",
    ),
    ("Fig-DG-variousEpsilon", "vary_epsilon", "sweep:Fig-sweep-trajectories", "ours: per ε"),
    ("Fig-DG-variousOmega", "vary_omega", "sweep:Fig-sweep-trajectories", "ours: per ω"),
    ("Fig-optimal-trajectory", "double_gyre", "Fig-optimal-trajectory", "ours: the least energy"),
)


def median_job(jobs: list[Job]) -> Job | None:
    """The finished job of the median energy ratio (the lower middle one of an even count)."""
    ranked = sorted(
        (j for j in jobs if j.ok and j.metrics.get("energy_ratio_median") is not None),
        key=lambda j: j.metrics["energy_ratio_median"],
    )
    ranked = ranked or [j for j in jobs if j.ok]
    return ranked[(len(ranked) - 1) // 2] if ranked else None


def copy_figures(folder: Path, studies: dict[str, list[Job]], out: Path) -> list[tuple]:
    """Copy the paper's figures as ours into ``out`` (each under :data:`FIGURE_BYTES`); the
    list of (name, file name, what, source job or sweep) of those found."""
    out.mkdir(parents=True, exist_ok=True)
    copied = []
    for name, study, source, what in FIGURES:
        if source.startswith("sweep:"):
            path, origin = folder / study / f"{source[6:]}.png", f"{study}/"
        else:
            job = median_job(studies[study])
            if job is None:
                continue
            path = job.folder / "eval" / f"{source}.png"
            origin = f"{study}/{job.number} (the median energy ratio's seed)"
        if path.is_file():
            small_copy(path, out / f"{name}.png")
            copied.append((name, f"{name}.png", what, origin))
    return copied


def small_copy(source: Path, target: Path, limit: int = FIGURE_BYTES) -> None:
    """``source`` as ``target``, scaled down until it is under ``limit`` bytes."""
    if source.stat().st_size < limit:
        shutil.copyfile(source, target)
        return
    image = Image.open(source).convert("RGB")
    scale = math.sqrt(limit / source.stat().st_size)
    while True:
        size = (max(1, int(image.width * scale)), max(1, int(image.height * scale)))
        image.resize(size, Image.LANCZOS).save(target, optimize=True)
        if target.stat().st_size < limit:
            return
        scale *= 0.85


# ------------------------------------------------------------------------------ the report
def markdown_table(rows: list[Row], tier: str) -> str:
    """The claims' table; a tier other than ``full`` labels every row's seeds with its name,
    so that no row of a smaller study is quoted as the paper-scale one."""
    label = "" if tier == "full" else f" (tier {tier})"
    lines = ["| claim | paper | ours: median [95 % CI] over seeds | seeds | verdict |"]
    lines.append("|---|---|---|---|---|")
    for r in rows:
        lines.append(f"| {r.claim} | {r.paper} | {r.ours} | {r.seeds}{label} | {r.verdict} |")
    return "\n".join(lines) + "\n"


def study_lines(name: str, jobs: list[Job], entry: dict[str, Any]) -> str:
    ok = sum(job.ok for job in jobs)
    failed = [job for job in jobs if not job.ok]
    text = (
        f"- **{name}**: {len(jobs)} job{'s' * (len(jobs) != 1)}, {ok} finished, "
        f"{len(failed)} failed or not run; "
        f"{entry.get('state', 'not run')}, {entry.get('seconds', 0) / 60:.1f} min"
    )
    if entry.get("jobs_at_once"):
        text += f" ({entry['jobs_at_once']} job{'s' * (entry['jobs_at_once'] != 1)} at once)"
    if entry.get("commit"):
        text += f", commit {entry['commit']}"
    for job in failed:
        text += f"\n  - job {job.number} failed: {job.note or 'no result'}"
    return text + "\n"


def write_report(
    folder: Path, state: dict[str, Any], names: list[str], docs: Path | None = None
) -> Path:
    """Write ``folder/report.md`` and its figures, of the studies ``names`` (and the same at
    ``docs``); its path."""
    studies: dict[str, list[Job]] = {}
    for name in names:
        try:
            studies[name] = read_sweep(folder / name)[0]
        except (FileNotFoundError, DamagedFileError):
            studies[name] = []
    rows = claims(studies)
    figures = copy_figures(folder, studies, folder / "figures")
    total = sum(e.get("seconds", 0) for e in state.get("studies", {}).values())
    missed = [r for r in rows if r.verdict.startswith("not reproduced")]
    text = [
        f"# Reproduction of {PAPER}\n",
        f"Tier **{state.get('tier')}**: {state.get('description', '')}. Written "
        f"{datetime.now():%Y-%m-%d %H:%M} by `python -m migration.reproduce "
        f"tier={state.get('tier')}` from the commit each study names below, on "
        f"{state.get('machine', 'this machine')}; the studies took {total / 3600:.2f} h of "
        f"wall-clock in all.\n",
        "Every number of ours is of the held-out test sets ([evaluation.md](evaluation.md)): "
        "each job's median over its test episodes, then the median over the seeds with its "
        f"{int(100 * CONFIDENCE)} % percentile bootstrap interval ({BOOTSTRAP_SAMPLES} "
        "resamples of the seeds; none for one seed). A verdict names the rule it applied to "
        "that median; the temperature rows give the difference of the arms' "
        "means over their seeds (with the temperature observed less without) and its interval "
        f"(each arm resampled within itself), and judge the interval. A swept value "
        f"{ROUTE_RULE}.\n",
        "## Claims\n",
        markdown_table(rows, str(state.get("tier"))),
        "\n## Not reproduced\n",
        "".join(f"- {r.claim}: the paper {r.paper}; ours {r.ours}.\n" for r in missed)
        or "Every comparable claim is reproduced.\n",
        "\n## Studies\n",
        "".join(
            study_lines(name, studies[name], state.get("studies", {}).get(name, {}))
            for name in names
        ),
        "\n## Figures\n",
        "".join(
            f"\n**{name}** ({what}; from {origin}):\n\n![{name}](figures/{file})\n"
            for name, file, what, origin in figures
        ),
    ]
    report = write_text_atomic(folder / "report.md", "\n".join(text))
    if docs is not None:
        figure_dir = docs.parent / "figures" / "reproduction"
        figure_dir.mkdir(parents=True, exist_ok=True)
        for _, file, _, _ in figures:
            shutil.copyfile(folder / "figures" / file, figure_dir / file)
        write_text_atomic(docs, report.read_text().replace("](figures/", "](figures/reproduction/"))
    return report
