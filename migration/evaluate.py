"""Evaluation: deterministic rollouts of a policy from the task's start, against the naive agent.

``python -m migration.evaluate <run dir>`` evaluates the policy a training run ended on
(``checkpoints/solved.pt`` when it stopped at the bar, else ``best.pt``) and writes
``eval/metrics.json`` and the flow's figures into ``<run dir>/eval``; ``--checkpoint last.pt``
(or another) writes into ``<run dir>/eval-last`` instead, so no evaluation overwrites another.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from migration import build
from migration.agents.naive import naive_trajectory, trajectory_energies
from migration.atomic import write_json_atomic
from migration.cases import cases
from migration.envs import ARRIVED, OUTCOME_NAMES, MigrationEnv
from migration.flows import Flow
from migration.run_folder import CHECKPOINTS, RunFolder, RunFolderBusy, read_episodes

Trajectory = dict[str, Any]  # see rollout_smart and naive_trajectory


def angle_correlation(
    u_propel: torch.Tensor, u_fluid: torch.Tensor, reference: torch.Tensor | None = None
) -> float:
    """Cross-correlation C of theta_propel and theta_fluid along a trajectory (paper eq. 9).

    Eq. 9 is Pearson's correlation of two angles, so its value depends on where the angles wrap
    around: a route heading along the branch cut scatters its angles between -pi and pi. The
    angles are measured from ``reference`` (a direction ``[2]``; evaluation passes the direction
    from start to goal) and wrapped to (-pi, pi], which puts the cut behind the migration and
    makes C the same when the whole task is rotated or mirrored. ``reference=None`` measures
    them from the +x axis, as ``atan2(v, u)``.

    Args:
        u_propel, u_fluid: velocities ``[K, 2]``.
    """
    ref = u_fluid.new_tensor([1.0, 0.0]) if reference is None else reference.to(u_fluid)

    def angle_from_reference(u: torch.Tensor) -> torch.Tensor:  # [K], in (-pi, pi]
        cross = ref[0] * u[:, 1] - ref[1] * u[:, 0]
        return torch.atan2(cross, u @ ref).double()

    theta_p, theta_f = angle_from_reference(u_propel), angle_from_reference(u_fluid)
    dp, df = theta_p - theta_p.mean(), theta_f - theta_f.mean()
    denom = dp.square().mean().sqrt() * df.square().mean().sqrt()
    return float((dp * df).mean() / denom) if denom > 0 else float("nan")


def circular_correlation(u_propel: torch.Tensor, u_fluid: torch.Tensor) -> float:
    """Circular correlation of theta_propel and theta_fluid (Jammalamadaka & SenGupta 2001).

    ``sum sin(a - a_bar) sin(b - b_bar) / sqrt(sum sin^2(a - a_bar) sum sin^2(b - b_bar))``
    with ``a_bar``, ``b_bar`` the circular means: it depends on no reference direction, is
    +1 for identical angle series, -1 for mirrored ones, unchanged when both are rotated.

    Args:
        u_propel, u_fluid: velocities ``[K, 2]``.
    """
    a = torch.atan2(u_propel[:, 1], u_propel[:, 0]).double()
    b = torch.atan2(u_fluid[:, 1], u_fluid[:, 0]).double()
    sa = torch.sin(a - torch.atan2(a.sin().sum(), a.cos().sum()))
    sb = torch.sin(b - torch.atan2(b.sin().sum(), b.cos().sum()))
    denom = (sa.square().sum() * sb.square().sum()).sqrt()
    return float((sa * sb).sum() / denom) if denom > 0 else float("nan")


@torch.no_grad()
def rollout_smart(env: MigrationEnv, actor) -> list[Trajectory]:
    """Deterministic episodes of ``actor``, one per agent of ``env`` (all released at its start).

    Returns one dict per episode: the trajectory (``time`` ``[K+1]``, ``position`` ``[K+1, 2]``,
    ``fluid_velocity``, ``propel_velocity`` ``[K, 2]``, ``E_propel``, ``E_total`` ``[K+1]``),
    its ``return``, ``outcome`` name, ``arrived`` flag and ``release_time`` (its flow-time
    offset).
    """
    max_steps = math.ceil(env.task.t_max / env.task.dt - 1e-6)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        data = env.rollout(
            max_steps, actor, break_when_any_done=env.num_agents == 1, auto_cast_to_device=True
        )
    episodes = []
    for i in range(env.num_agents):  # a handful of evaluation episodes, for bookkeeping only
        ep = data[i]
        done = ep["next", "done"].squeeze(-1)
        k = int(done.nonzero()[0]) + 1 if done.any() else done.numel()  # steps until first done
        ep = ep[:k]
        trajectory = trajectory_energies(
            torch.cat([ep["time"][:1, 0], ep["next", "time"][:, 0]]),
            torch.cat([ep["position"][:1], ep["next", "position"]]),
            ep["next", "fluid_velocity"],
            ep["next", "propel_velocity"],
            env.task.dt,
        )
        outcome = int(ep["next", "outcome"][-1])
        trajectory.update(
            {
                "return": float(ep["next", "reward"].sum()),
                "outcome": OUTCOME_NAMES[outcome],
                "arrived": outcome == ARRIVED,
                "action_finite": bool(torch.isfinite(ep["action"]).all()),
                "release_time": float(ep["flow_time_offset"][0, 0]),
            }
        )
        episodes.append(trajectory)
    return episodes


@dataclass
class Evaluation:
    """A policy's evaluation episodes, their naive twins and the metrics over them."""

    flow: Flow
    start: tuple[float, float]
    goal: tuple[float, float]
    smart: list[Trajectory]
    naive: list[Trajectory]  # the naive agent of each smart episode (same release, same time)
    metrics: dict[str, Any]

    @property
    def best(self) -> int:
        """The episode with the highest return (the paper's single best trajectory)."""
        return max(range(len(self.smart)), key=lambda i: self.smart[i]["return"])


def evaluate_policy(env: MigrationEnv, actor) -> Evaluation:
    """Metrics of a policy (the keys of ``eval/metrics.json``) over the episodes of ``env``.

    ``env`` holds one agent per evaluation episode, every one released at ``env.task.start``
    (each at its own flow time). Energies are compared only where the smart agent arrived:
    the naive agent is defined by the same arrival time, so an episode that does not arrive
    has no energy ratio (all energy figures are None when none arrives).
    """
    smart = rollout_smart(env, actor)
    if not all(ep["action_finite"] for ep in smart):
        raise FloatingPointError("the policy produced NaN or infinite actions; no metrics written")
    naive = [
        naive_trajectory(
            env.flow, env.start, env.goal, float(ep["time"][-1]), env.task.dt, ep["release_time"]
        )
        for ep in smart
    ]
    arrived = [i for i, ep in enumerate(smart) if ep["arrived"]]
    heading = env.goal - env.start  # [2], the reference direction of the angles in eq. 9

    def final(trajectories: list[Trajectory], key: str) -> list[float]:
        return [float(trajectories[i][key][-1]) for i in arrived]

    ratios = [
        s / n for s, n in zip(final(smart, "E_propel"), final(naive, "E_propel"), strict=True)
    ]
    metrics = {
        "episodes": len(smart),
        "success_rate": len(arrived) / len(smart),
        "arrival_time": _mean(final(smart, "time")),
        "E_propel_smart": _mean(final(smart, "E_propel")),
        "E_propel_naive": _mean(final(naive, "E_propel")),
        "energy_ratio": _mean(ratios),
        "energy_ratio_median": statistics.median(ratios) if ratios else None,
        "energy_ratio_quartiles": _quartiles(ratios),
        "E_total_smart": _mean(final(smart, "E_total")),
        "E_total_naive": _mean(final(naive, "E_total")),
        "angle_correlation": _mean(
            [
                angle_correlation(ep["propel_velocity"], ep["fluid_velocity"], heading)
                for ep in smart
            ]
        ),
        "angle_correlation_lab_frame": _mean(
            [angle_correlation(ep["propel_velocity"], ep["fluid_velocity"]) for ep in smart]
        ),
        "angle_correlation_circular": _mean(
            [circular_correlation(ep["propel_velocity"], ep["fluid_velocity"]) for ep in smart]
        ),
        "return": _mean([ep["return"] for ep in smart]),
        "outcomes": [ep["outcome"] for ep in smart],
        "release_times": [ep["release_time"] for ep in smart],
    }
    start, goal = tuple(env.task.start), tuple(env.task.goal)
    return Evaluation(env.flow, start, goal, smart, naive, metrics)


def _mean(values: list[float]) -> float | None:
    return float(sum(values) / len(values)) if values else None


def _quartiles(values: list[float]) -> list[float] | None:
    if len(values) < 2:
        return [values[0], values[0]] if values else None
    q1, _, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return [q1, q3]


def is_solved(metrics: dict[str, Any], solved) -> bool:
    """Whether an evaluation meets the bar of ``solved`` (a :class:`SolvedConfig`): enough
    releases arrive, early enough, with a median energy ratio and angle correlation in bounds."""
    if not metrics["success_rate"] or metrics["success_rate"] < solved.min_success_rate:
        return False
    correlation = metrics["angle_correlation"]
    return (
        metrics["energy_ratio_median"] <= solved.max_energy_ratio
        and correlation is not None
        and correlation >= solved.min_angle_correlation
        and metrics["arrival_time"] <= solved.max_arrival_time
    )


def evaluate_run(run_dir: str | Path, checkpoint: str | None = None) -> dict[str, Any]:
    """Evaluate a training run's checkpoint (default: the policy training ended on); write
    ``metrics.json`` and the flow's figures into its evaluation folder, holding the folder's
    writer lock (:meth:`RunFolder.writer_lock`)."""
    run = RunFolder(run_dir)
    cfg = run.load_config()
    with run.writer_lock():
        final = run.final_checkpoint(cfg)
        checkpoint = checkpoint or final
        env = build.make_eval_env(cfg, build.make_flow(cfg.flow))
        actor = run.load_policy(cfg, env, checkpoint)
        evaluation = evaluate_policy(env, actor)
        return write_evaluation(run, cfg, evaluation, run.eval_dir(checkpoint, final), checkpoint)


def write_evaluation(
    run: RunFolder, cfg, evaluation: Evaluation, out: Path, checkpoint: str | None
) -> dict[str, Any]:
    """Write ``out/metrics.json`` (with the flow and the checkpoint evaluated) and, unless
    ``eval.figures`` is off, the flow's figures into ``out``; return the metrics."""
    metrics = {"flow": asdict(cfg.flow), **evaluation.metrics, "checkpoint": checkpoint}
    write_json_atomic(run.metrics_json(out), metrics)
    case = cases()[cfg.flow.name]
    if cfg.eval.figures and case.figures is not None:
        episodes = read_episodes(run.episodes_csv) if run.episodes_csv.is_file() else None
        case.figures(out, evaluation, episodes)
    return metrics


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.evaluate", description=__doc__)
    parser.add_argument("run_dir", help="a training run folder (holds .hydra/ and checkpoints/)")
    parser.add_argument(
        "--checkpoint",
        choices=CHECKPOINTS,
        help="default: the policy training ended on (solved.pt if it stopped at the bar, "
        "else best.pt), evaluated into eval/; any other into eval-<name>/",
    )
    args = parser.parse_args(argv)
    try:
        metrics = evaluate_run(args.run_dir, args.checkpoint)
    except (FileNotFoundError, ValueError, FloatingPointError, RunFolderBusy) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    width = max(map(len, metrics))
    for key, value in metrics.items():
        print(f"{key:>{width}s}: {value}")


if __name__ == "__main__":
    main()
