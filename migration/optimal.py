"""``python -m migration.optimal <run dir>``: how far a run's policy is from the least energy.

For every test episode the policy arrived in (the held-out test set of :mod:`migration.splits`,
as ``python -m migration.evaluate`` scores it), the least propulsion energy of any control from
the same start, at the same flow time (a recorded flow: the same recording, each release at its
own flow time), arriving by the same step, with the agent's own bound and time step and the
domain as a constraint (:mod:`migration.least_energy`: collocation, then direct shooting,
through the differentiable flow, many initial guesses as one batch: the naive agent's control,
the policy's own actions and random ones). It adds to ``eval/metrics.json`` (atomically):

- ``E_propel_optimal``: the mean least energy over the episodes that arrived (as
  ``E_propel_smart``); ``optimality_gap``: the median of E_smart / E_optimal over them, with
  ``optimality_gap_quartiles``;
- ``optimal``: per episode the three energies, the gap and the share of restarts that agree
  with the best (within ``agreement``); the settings, the wall-clock, and the energy-time curve
  of the paper's start: the least energy against the arrival time T, the shortest T found
  feasible, the smart and naive agents' points.

It writes ``optimal.csv`` (a row per test episode), ``optimal.pt`` (the optimal controls) and
the figures ``Fig-optimal-trajectory`` (the optimal, smart and naive trajectories of the paper's
start over the flow and its FTLE field), ``Fig-optimal-energy`` (their E_propel against time)
and ``Fig-energy-time`` into the evaluation folder, holding the run folder's writer lock.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from migration import build
from migration.agents.naive import naive_trajectories
from migration.arguments import int_in, seed
from migration.atomic import save_torch_atomic, write_json_atomic, write_text_atomic
from migration.checks import ConfigError
from migration.envs import MigrationEnv
from migration.least_energy import (
    ShootingResult,
    ShootingSettings,
    least_energy,
    naive_guess,
    released,
    trajectories,
)
from migration.metrics import Evaluation, Trajectory, _quartiles
from migration.persistence import stored_config
from migration.rollouts import evaluate_actor
from migration.run_folder import CHECKPOINTS, RunFolder, RunFolderBusy
from migration.splits import TEST, is_recorded

CURVE_POINTS = 12  # arrival times of the energy-time curve


def optimal_run(
    run_dir: str | Path,
    settings: ShootingSettings,
    checkpoint: str | None = None,
    curve_points: int = CURVE_POINTS,
    progress: bool = True,
) -> dict[str, Any]:
    """Compute the least energies of a run's test set and its paper start's energy-time curve;
    add them to the evaluation's ``metrics.json``, write the table, controls and figures;
    return what was added."""
    settings.check()
    run = RunFolder(run_dir)
    if not run.config_yaml.is_file():  # before the lock, which would create the folder
        raise FileNotFoundError(f"{run.root} is not a training run folder: no {run.config_yaml}")
    cfg = stored_config(run)
    if cfg.eval.pairs > 0:
        raise ConfigError(f"eval.pairs={cfg.eval.pairs} is not allowed: a run of fixed endpoints")
    final = run.final_checkpoint(cfg.train.stop_when_solved)
    checkpoint = checkpoint or final
    out = run.eval_dir(checkpoint, final)
    metrics_path = run.metrics_json(out)
    if not metrics_path.is_file():
        raise FileNotFoundError(
            f"{metrics_path} is missing: run python -m migration.evaluate {run.root} first"
        )
    with run.writer_lock():
        torch.set_num_threads(cfg.train.threads)
        test = build.make_test_envs(cfg)[TEST]
        actor = build.load_policy(cfg, test, run.checkpoint(checkpoint))
        evaluation = evaluate_actor(test, actor)
        started = time.perf_counter()
        arrived, result = test_set_optimum(test, evaluation, settings, progress)
        wall = time.perf_counter() - started
        episode = figure_episode(cfg, evaluation)
        added = optimal_metrics(evaluation, arrived, result, settings, wall)
        curve = None
        if curve_points > 0:
            curve = energy_time_curve(test, evaluation, episode, settings, curve_points, progress)
            added["optimal"]["energy_time"] = curve
        metrics = json.loads(metrics_path.read_text())
        metrics.update(added)
        write_json_atomic(metrics_path, metrics)
        write_text_atomic(out / "optimal.csv", optimal_csv(added["optimal"]))
        save_torch_atomic(
            out / "optimal.pt",
            {"episodes": torch.tensor(arrived), "actions": result.actions, "steps": result.steps},
        )
        if cfg.eval.figures:
            optimum = trajectories(released(test, torch.tensor(arrived)), result)
            draw(out, evaluation, episode, dict(zip(arrived, optimum, strict=True)), curve)
    return added


def test_set_optimum(
    test: MigrationEnv, evaluation: Evaluation, settings: ShootingSettings, progress: bool
) -> tuple[list[int], ShootingResult]:
    """The least energy of every test episode the policy arrived in, by its own arrival step,
    as one batch: the episodes and the result."""
    arrived = [i for i, ep in enumerate(evaluation.smart) if ep["arrived"]]
    if not arrived:
        raise ValueError("the policy arrived in no test episode: no arrival time to optimise for")
    env = released(test, torch.tensor(arrived))
    steps = torch.tensor([len(evaluation.smart[i]["propel_velocity"]) for i in arrived])
    smart = [evaluation.smart[i]["propel_velocity"] / test.task.propel_max for i in arrived]
    guesses = [naive_guess(env, steps), torch.nn.utils.rnn.pad_sequence(smart, batch_first=True)]
    return arrived, least_energy(
        env, steps, settings, guesses, bar(settings, "least energy, test set", progress)
    )


def bar(settings: ShootingSettings, title: str, progress: bool):
    """A progress callback over the optimiser's iterations (tqdm), or None."""
    if not progress:
        return None
    total = settings.iterations + settings.polish  # the collocation's, then the polish's
    line = tqdm(total=total, desc=title)

    def report(i: int, record: dict[str, float]) -> None:
        line.update(1)
        line.set_postfix(feasible=f"{record['feasible_share']:.2f}", penalty=record["penalty"])
        if i == total - 1:
            line.close()

    return report


def figure_episode(cfg: Any, evaluation: Evaluation) -> int:
    """The episode of the flow's figures: the paper's start at flow time 0 (episode 0), or in a
    recorded flow the release of the highest return (:mod:`migration.cases`)."""
    return evaluation.best if is_recorded(cfg) else 0


def energy_time_curve(
    test: MigrationEnv,
    evaluation: Evaluation,
    episode: int,
    settings: ShootingSettings,
    points: int,
    progress: bool,
) -> dict[str, Any]:
    """The least energy of test episode ``episode`` against the arrival time T: ``points``
    arrival steps from a tenth of the episode's time limit to all of it (and the smart agent's
    own, where it arrived), one batch; its running minimum (arrival *by* T: a control found for
    an earlier T serves every later one); the shortest T found feasible on that grid, and the
    smart and naive agents' points ``(T, E)``."""
    task = test.task
    limit = math.floor(task.t_max / task.dt + 1e-6)
    grid = torch.linspace(max(1, limit // 10), limit, points).round().long()
    smart = evaluation.smart[episode]
    own = len(smart["propel_velocity"])
    if smart["arrived"]:
        grid = torch.cat([grid, torch.tensor([own])])
    grid = grid.unique()  # sorted
    env = released(test, torch.full((len(grid),), episode))
    result = least_energy(
        env,
        grid,
        settings,
        [naive_guess(env, grid)],
        bar(settings, "least energy against T", progress),
    )
    times = (grid * task.dt).tolist()
    energy = [None if math.isnan(e) else e for e in result.energy.tolist()]
    feasible = [t for t, e in zip(times, energy, strict=True) if e is not None]
    naive = naive_trajectories(
        test.flow,
        smart["start"][None].expand(len(grid), 2),
        smart["goal"][None].expand(len(grid), 2),
        times,
        task.dt,
        [smart["release_time"]] * len(grid),
    )
    by_time, least = [], math.inf  # the least found at any arrival time up to T
    for e in energy:
        least = min(least, math.inf if e is None else e)
        by_time.append(None if math.isinf(least) else least)
    curve: dict[str, Any] = {
        "episode": episode,
        "T": times,
        "E_optimal": energy,
        "E_optimal_by_T": by_time,
        "E_naive": [float(ep["E_propel"][-1]) for ep in naive],
        "restart_agreement": result.agreement.tolist(),
        "shortest_feasible_T": feasible[0] if feasible else None,
        "grid_step": times[1] - times[0] if len(times) > 1 else None,
    }
    if smart["arrived"]:
        curve["smart"] = [own * task.dt, float(smart["E_propel"][-1])]
        curve["naive"] = [own * task.dt, float(evaluation.naive[episode]["E_propel"][-1])]
    return curve


def optimal_metrics(
    evaluation: Evaluation,
    arrived: list[int],
    result: ShootingResult,
    settings: ShootingSettings,
    wall: float,
) -> dict[str, Any]:
    """The keys added to ``metrics.json`` (module docstring)."""
    count = len(evaluation.smart)
    per_episode: dict[str, list] = {
        key: [None] * count
        for key in ("E_optimal", "E_smart", "E_naive", "optimality_gap", "restart_agreement")
    }
    for row, i in enumerate(arrived):
        e_smart = float(evaluation.smart[i]["E_propel"][-1])
        e_naive = float(evaluation.naive[i]["E_propel"][-1])
        per_episode["E_smart"][i], per_episode["E_naive"][i] = e_smart, e_naive
        e_opt = float(result.energy[row])
        if math.isfinite(e_opt):
            per_episode["E_optimal"][i] = e_opt
            per_episode["optimality_gap"][i] = e_smart / e_opt if e_opt > 0 else None
            per_episode["restart_agreement"][i] = float(result.agreement[row])
    gaps = [g for g in per_episode["optimality_gap"] if g is not None]
    found = [e for e in per_episode["E_optimal"] if e is not None]
    agreement = [a for a in per_episode["restart_agreement"] if a is not None]
    return {
        "E_propel_optimal": statistics.fmean(found) if found else None,
        "optimality_gap": statistics.median(gaps) if gaps else None,
        "optimality_gap_quartiles": _quartiles(gaps),
        "optimal": {
            "episodes": per_episode,
            "arrived": len(arrived),
            "found": len(found),
            "E_optimal_median": statistics.median(found) if found else None,
            "E_smart_median": _median_of(per_episode["E_smart"]),
            "E_naive_median": _median_of(per_episode["E_naive"]),
            "restart_agreement_median": statistics.median(agreement) if agreement else None,
            "settings": asdict(settings),
            "wall_s": wall,
        },
    }


def _median_of(values: list[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return statistics.median(kept) if kept else None


CSV_COLUMNS = ("episode", "E_optimal", "E_smart", "E_naive", "optimality_gap", "restart_agreement")


def optimal_csv(optimal: dict[str, Any]) -> str:
    """A row per test episode (:data:`CSV_COLUMNS`); empty where the policy did not arrive or
    no feasible control was found."""
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(CSV_COLUMNS)
    episodes = optimal["episodes"]
    for i in range(len(episodes["E_smart"])):
        row = [episodes[key][i] for key in CSV_COLUMNS[1:]]
        writer.writerow([i, *("" if v is None else f"{v:.6g}" for v in row)])
    return text.getvalue()


# ------------------------------------------------------------------------------------ figures
def draw(
    out: Path,
    evaluation: Evaluation,
    episode: int,
    optimum: dict[int, Trajectory | None],
    curve: dict[str, Any] | None,
) -> list[Path]:
    """The three figures of the module docstring, of test episode ``episode``."""
    from migration import plots  # matplotlib is imported only where figures are drawn

    smart, naive = evaluation.smart[episode], evaluation.naive[episode]
    best = optimum.get(episode)
    drawn = {} if curve is None else {"Fig-energy-time": figure_energy_time(curve)}
    if best is not None:
        drawn["Fig-optimal-trajectory"] = figure_three_paths(evaluation.flow, smart, naive, best)
        drawn["Fig-optimal-energy"] = figure_three_energies(smart, naive, best)
    return plots.save_figures(out, drawn)


def figure_three_paths(flow, smart: Trajectory, naive: Trajectory, optimal: Trajectory):
    """The optimal, smart and naive paths over the flow at the release and, beneath, the
    forward FTLE field of the flow there (:mod:`migration.flows.lyapunov`)."""
    import matplotlib.pyplot as plt

    from migration import plots
    from migration.flows.lyapunov import ftle_field

    fig, ax = plt.subplots(figsize=(8, 4.4), constrained_layout=True)
    release = smart.get("release_time", 0.0)
    horizon = float(smart["time"][-1])
    field = ftle_field(flow, [release], horizon)
    image = ax.imshow(
        field.forward[0].numpy(),
        origin="lower",
        extent=(0, flow.length, 0, flow.height),
        cmap="Greys",
        alpha=0.8,
    )
    plots.draw_flow_vectors(ax, flow, release, flow.max_speed).set_alpha(0.35)
    for traj, label, style in (
        (naive, "naive", dict(color="tab:gray", ls="--", lw=2)),
        (smart, "smart", dict(color="tab:blue", lw=5, alpha=0.5)),
        (optimal, "least energy", dict(color="tab:red", lw=2)),
    ):
        pos = traj["position"].numpy()
        energy = float(traj["E_propel"][-1])
        ax.plot(pos[:, 0], pos[:, 1], label=f"{label} (E = {energy:.3g})", **style)
    plots.draw_domain(ax, flow, smart["start"].tolist(), smart["goal"].tolist())
    ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    ax.set_title(f"released at t = {release:.4g}, arrival by T = {horizon:.4g}")
    fig.colorbar(image, ax=ax, label=f"forward FTLE over {horizon:.3g}", shrink=0.8)
    return fig


def figure_three_energies(smart: Trajectory, naive: Trajectory, optimal: Trajectory):
    """Cumulative E_propel of the three against time."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for traj, label, color in (
        (naive, "naive", "tab:gray"),
        (smart, "smart", "tab:blue"),
        (optimal, "least energy", "tab:red"),
    ):
        ax.plot(traj["time"], traj["E_propel"], color=color, lw=2, label=label)
    ax.set_xlabel("t")
    ax.set_ylabel("E_propel")
    ax.legend()
    return fig


def figure_energy_time(curve: dict[str, Any]):
    """The least energy against the arrival time, the naive agent's, the smart agent's point."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    pairs = [(t, e) for t, e in zip(curve["T"], curve["E_optimal"], strict=True) if e is not None]
    if pairs:
        ax.plot(*zip(*pairs, strict=True), "o", color="tab:red", label="least energy, arrival at T")
        running = zip(curve["T"], curve["E_optimal_by_T"], strict=True)
        by_time = [(t, e) for t, e in running if e is not None]  # an energy of 0 is one found
        ax.step(*zip(*by_time, strict=True), where="post", color="tab:red", label="... by T")
    ax.plot(curve["T"], curve["E_naive"], "--", color="tab:gray", label="naive (unbounded)")
    if "smart" in curve:
        ax.plot(*curve["smart"], "s", color="tab:blue", ms=9, label="smart")
        ax.plot(*curve["naive"], "D", color="tab:gray", ms=7)
    if curve["shortest_feasible_T"] is not None:
        ax.axvline(curve["shortest_feasible_T"], color="k", ls=":", label="shortest feasible T")
    ax.set_yscale("log")
    ax.set_xlabel("arrival time T")
    ax.set_ylabel("E_propel")
    ax.legend(fontsize=8)
    return fig


# ---------------------------------------------------------------------------------- command
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.optimal", description=__doc__)
    parser.add_argument("run_dir", help="a training run folder, evaluated (holds eval/)")
    defaults = ShootingSettings()  # inner: 50 iterations, at most half of them
    parser.add_argument(
        "--restarts",
        type=int_in(2, 4096),
        default=defaults.restarts,
        help=f"initial guesses per problem, the naive and the policy's included "
        f"(default {defaults.restarts})",
    )
    parser.add_argument(
        "--iterations",
        type=int_in(1, 100_000),
        default=defaults.iterations,
        help=f"L-BFGS iterations of the collocation (default {defaults.iterations})",
    )
    parser.add_argument(
        "--polish",
        type=int_in(0, 100_000),
        default=defaults.polish,
        help=f"L-BFGS iterations of direct shooting after it (default {defaults.polish})",
    )
    parser.add_argument(
        "--curve-points",
        type=int_in(0, 1000),
        default=CURVE_POINTS,
        help=f"arrival times of the energy-time curve (default {CURVE_POINTS}; 0: no curve)",
    )
    parser.add_argument("--seed", type=seed, default=defaults.seed, help="seed of the guesses")
    parser.add_argument(
        "--checkpoint", choices=CHECKPOINTS, help="default: the policy training ended on"
    )
    args = parser.parse_args(argv)
    settings = ShootingSettings(
        restarts=args.restarts, iterations=args.iterations, polish=args.polish, seed=args.seed
    )
    try:
        added = optimal_run(args.run_dir, settings, args.checkpoint, args.curve_points)
    except (OSError, ValueError, RuntimeError, RunFolderBusy) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    optimal = added["optimal"]
    curve = optimal.get("energy_time", {"shortest_feasible_T": "(no curve)"})
    print(f"{'E_optimal (median)':>28s}: {optimal['E_optimal_median']}")
    print(f"{'E_smart (median)':>28s}: {optimal['E_smart_median']}")
    print(f"{'E_naive (median)':>28s}: {optimal['E_naive_median']}")
    print(f"{'optimality_gap (median)':>28s}: {added['optimality_gap']}")
    print(f"{'optimality_gap_quartiles':>28s}: {added['optimality_gap_quartiles']}")
    print(f"{'restart agreement (median)':>28s}: {optimal['restart_agreement_median']}")
    print(f"{'shortest feasible T':>28s}: {curve['shortest_feasible_T']}")
    print(f"{'wall-clock, test set (s)':>28s}: {optimal['wall_s']:.1f}")


if __name__ == "__main__":
    main()
