"""Evaluation: deterministic rollouts of a policy from the task's start, against the naive agent.

``python -m migration.evaluate <run dir>`` loads ``checkpoints/best.pt`` of a training run and
writes ``eval/metrics.json`` and the paper's double-gyre figures into ``<run dir>/eval``.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from migration.agents.naive import naive_trajectory, trajectory_energies
from migration.atomic import write_json_atomic
from migration.envs import ARRIVED, OUTCOME_NAMES, MigrationEnv
from migration.plots import write_double_gyre_figures
from migration.runs import load_run, task_params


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


@torch.no_grad()
def rollout_smart(env: MigrationEnv, actor) -> list[dict[str, Any]]:
    """Deterministic episodes of ``actor``, one per agent of ``env`` (all released at its start).

    Returns one dict per episode: the trajectory (``time`` ``[K+1]``, ``position`` ``[K+1, 2]``,
    ``fluid_velocity``, ``propel_velocity`` ``[K, 2]``, ``E_propel``, ``E_total`` ``[K+1]``),
    its ``return``, ``outcome`` name and ``arrived`` flag.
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
            }
        )
        episodes.append(trajectory)
    return episodes


def evaluate_policy(
    env: MigrationEnv, actor, flow_description: dict
) -> tuple[dict[str, Any], list[dict], list[dict]]:
    """Metrics of a policy (keys of DESIGN.md) and the smart and naive trajectories.

    ``env`` holds one agent per evaluation episode, every one released at ``env.task.start``.
    """
    smart = rollout_smart(env, actor)
    if not all(ep["action_finite"] for ep in smart):
        raise FloatingPointError("the policy produced NaN or infinite actions; no metrics written")
    naive = [
        naive_trajectory(env.flow, env.start, env.goal, float(ep["time"][-1]), env.task.dt)
        for ep in smart
    ]
    arrived = [ep["arrived"] for ep in smart]
    heading = env.goal - env.start  # [2], the reference direction of the angles in eq. 9

    def mean(values: list[float]) -> float | None:
        return float(sum(values) / len(values)) if values else None

    e_smart = [float(ep["E_propel"][-1]) for ep in smart]
    e_naive = [float(ep["E_propel"][-1]) for ep in naive]
    metrics = {
        "flow": flow_description,
        "episodes": len(smart),
        "success_rate": mean([float(a) for a in arrived]),
        "arrival_time": mean([float(ep["time"][-1]) for ep in smart if ep["arrived"]]),
        "E_propel_smart": mean(e_smart),
        "E_propel_naive": mean(e_naive),
        "energy_ratio": mean([s / n for s, n in zip(e_smart, e_naive, strict=True)]),
        "E_total_smart": mean([float(ep["E_total"][-1]) for ep in smart]),
        "E_total_naive": mean([float(ep["E_total"][-1]) for ep in naive]),
        "angle_correlation": mean(
            [
                angle_correlation(ep["propel_velocity"], ep["fluid_velocity"], heading)
                for ep in smart
            ]
        ),
        "angle_correlation_lab_frame": mean(
            [angle_correlation(ep["propel_velocity"], ep["fluid_velocity"]) for ep in smart]
        ),
        "return": mean([ep["return"] for ep in smart]),
        "outcomes": [ep["outcome"] for ep in smart],
    }
    return metrics, smart, naive


def is_solved(metrics: dict[str, Any], solved) -> bool:
    """Whether an evaluation meets the bar of ``solved`` (a :class:`SolvedConfig`)."""
    return (
        metrics["success_rate"] == 1.0
        and metrics["energy_ratio"] <= solved.max_energy_ratio
        and metrics["angle_correlation"] >= solved.min_angle_correlation
        and metrics["arrival_time"] <= solved.max_arrival_time
    )


def evaluate_run(run_dir: str | Path, checkpoint: str = "best.pt") -> dict[str, Any]:
    """Evaluate a training run's checkpoint; write ``eval/metrics.json`` and the figures."""
    run_dir = Path(run_dir)
    cfg, flow, actor = load_run(run_dir, checkpoint)
    env = make_eval_env(cfg, flow)
    metrics, smart, naive = evaluate_policy(env, actor, flow_description(cfg))
    metrics["checkpoint"] = checkpoint
    out = run_dir / "eval"
    write_json_atomic(out / "metrics.json", metrics)
    if cfg.eval.figures:
        write_double_gyre_figures(out, flow, smart[0], naive[0], run_dir / "episodes.csv", cfg)
    return metrics


def make_eval_env(cfg, flow) -> MigrationEnv:
    """One agent per evaluation episode, all released at the task's start."""
    task = task_params(cfg.env, random_start_fraction=0.0)
    return MigrationEnv(flow, task, num_agents=cfg.eval.episodes, device=cfg.device, seed=cfg.seed)


def flow_description(cfg) -> dict:
    return asdict(cfg.flow)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.evaluate", description=__doc__)
    parser.add_argument("run_dir", help="a training run folder (holds .hydra/ and checkpoints/)")
    parser.add_argument(
        "--checkpoint", default="best.pt", choices=["best.pt", "last.pt", "solved.pt"]
    )
    args = parser.parse_args(argv)
    try:
        metrics = evaluate_run(args.run_dir, args.checkpoint)
    except (FileNotFoundError, ValueError, FloatingPointError) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    for key, value in metrics.items():
        print(f"{key:>28s}: {value}")


if __name__ == "__main__":
    main()
