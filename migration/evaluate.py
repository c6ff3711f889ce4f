"""Evaluation: deterministic rollouts of a policy from the task's start, against the naive agent.

``python -m migration.evaluate <run dir>`` evaluates the policy a training run ended on
(``checkpoints/solved.pt`` when it stopped at the bar, else ``best.pt``) and writes
``eval/metrics.json`` and the flow's figures into ``<run dir>/eval``; ``--checkpoint last.pt``
(or another) writes into ``<run dir>/eval-last`` instead, so no evaluation overwrites another.

``python -m migration.evaluate <run dir> flow.A=0.12`` evaluates the policy in a flow it was not
trained in (any ``flow.*`` field but ``flow.name``; ``eval.*`` fields too, e.g. ``eval.pairs=100``)
into ``<run dir>/eval-flow.A=0.12``; its metrics record ``evaluated_in`` and ``trained_flow``.

A run with ``eval.pairs`` > 0 is evaluated over that many held-out origin-destination pairs
(:func:`evaluate_pairs`): the metrics, ``pairs.csv`` (a row per pair) and Fig-traj_and_ecompare.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import statistics
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import OverrideType
from hydra.errors import HydraException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from migration import build, schema
from migration.agents.naive import naive_trajectory, trajectory_energies
from migration.agents.sac import SnapshotPolicy, policy_snapshot
from migration.atomic import write_json_atomic, write_text_atomic
from migration.cases import cases
from migration.checks import ConfigError, require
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
    its ``return``, ``outcome`` name, ``arrived`` flag, ``release_time`` (its flow-time
    offset) and its ``start`` and ``goal`` ``[2]``.
    """
    max_steps = math.ceil(env.task.t_max / env.task.dt - 1e-6)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        data = rollout_until_all_done(env, actor, max_steps)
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
                "start": ep["position"][0],
                "goal": ep["goal"][0],
            }
        )
        episodes.append(trajectory)
    return episodes


def rollout_until_all_done(env: MigrationEnv, policy, max_steps: int) -> TensorDictBase:
    """The steps ``[N, K]`` of all N agents of ``env`` from its reset, until every agent has
    been done at least once, or for ``max_steps``.

    An agent's steps after its first done are not read, so it steps on with the others, where
    TorchRL's ``env.rollout(break_when_all_done=True)`` would keep it still by merging each of
    its steps with its last one (``torch.where`` over the whole step: up to a third
    of an evaluation's time); the steps up to each agent's first done are the same to the bit.
    """
    tensordict = env.reset()
    steps = []
    done_once = torch.zeros(env.batch_size, dtype=torch.bool, device=env.device)  # [N]
    for _ in range(max_steps):
        tensordict = env.step(policy(tensordict))
        steps.append(tensordict)
        done_once |= tensordict["next", "done"].squeeze(-1)
        if done_once.all():
            break
        tensordict = step_mdp(tensordict)  # the next step's input: its "next" entries
    return torch.stack(steps, dim=env.batch_dims)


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
    (each at its own flow time), or each at its own origin-destination pair. Energies are
    compared only where the smart agent arrived: the naive agent is defined by the same arrival
    time, so an episode that does not arrive has no energy ratio (all energy figures are None
    when none arrives).
    """
    return evaluation_of(env, rollout_smart(env, actor))


def evaluate_actor(env: MigrationEnv, actor) -> Evaluation:
    """:func:`evaluate_policy` of a trained actor (:func:`migration.agents.sac.make_actor`),
    through :class:`SnapshotPolicy` as every evaluation of one is: the evaluation of a snapshot
    during training and that of the same policy saved and loaded agree to the bit."""
    return evaluate_snapshots(env, actor, [policy_snapshot(actor)])[0]


def evaluate_snapshots(env: MigrationEnv, actor, snapshots: list) -> list[Evaluation]:
    """:func:`evaluate_policy` of each of S parameter snapshots of ``actor``
    (:func:`migration.agents.sac.policy_snapshot`), all in one rollout.

    ``env`` holds S times the E episodes of one evaluation (``make_eval_env(..., copies=S)``),
    snapshot s acting for agents ``s*E .. (s+1)*E - 1``; each evaluation is, to the bit, the one
    the snapshot gets alone (S = 1) on E agents (tests/test_snapshots.py).
    """
    smart = rollout_smart(env, SnapshotPolicy(actor, snapshots))
    e = len(smart) // len(snapshots)  # episodes per evaluation
    return [evaluation_of(env, smart[s * e : (s + 1) * e]) for s in range(len(snapshots))]


def evaluation_of(env: MigrationEnv, smart: list[Trajectory]) -> Evaluation:
    """The :class:`Evaluation` of the smart episodes ``smart`` (from :func:`rollout_smart` in
    ``env``): their naive twins and the metrics over them."""
    if not all(ep["action_finite"] for ep in smart):
        raise FloatingPointError("the policy produced NaN or infinite actions; no metrics written")
    naive = [
        naive_trajectory(
            env.flow,
            ep["start"],
            ep["goal"],
            float(ep["time"][-1]),
            env.task.dt,
            ep["release_time"],
        )
        for ep in smart
    ]
    arrived = [i for i, ep in enumerate(smart) if ep["arrived"]]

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
            [  # angles from each episode's start-to-goal direction [2]
                angle_correlation(ep["propel_velocity"], ep["fluid_velocity"], heading(ep))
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
    best = max(smart, key=lambda ep: ep["return"])  # Evaluation.best, drawn with its own points
    start, goal = tuple(best["start"].tolist()), tuple(best["goal"].tolist())
    return Evaluation(env.flow, start, goal, smart, naive, metrics)


def heading(episode: Trajectory) -> torch.Tensor:
    """The direction ``[2]`` from an episode's start to its goal (the reference of eq. 9)."""
    return episode["goal"] - episode["start"]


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


def evaluate_pairs(env: MigrationEnv, actor) -> Evaluation:
    """:func:`evaluate_policy` over an ``env`` of one agent per origin-destination pair
    (:func:`migration.build.make_pairs_eval_env`), with the metrics of the pairs added:
    ``pairs``, the share where the smart agent spent less than the naive one, the spread of the
    arrival times and energy ratios."""
    evaluation = evaluate_actor(env, actor)
    arrived = [i for i, ep in enumerate(evaluation.smart) if ep["arrived"]]
    times = [float(evaluation.smart[i]["time"][-1]) for i in arrived]
    ratios = [energy_ratio(evaluation, i) for i in arrived]
    evaluation.metrics.update(
        pairs=len(evaluation.smart),
        smart_cheaper_share=_mean([float(r < 1) for r in ratios]),
        arrival_time_median=statistics.median(times) if times else None,
        arrival_time_quartiles=_quartiles(times),
        energy_ratio_deciles=_deciles(ratios),
    )
    return evaluation


def energy_ratio(evaluation: Evaluation, i: int) -> float | None:
    """E_propel of smart episode ``i`` over its naive twin's; None where it did not arrive."""
    if not evaluation.smart[i]["arrived"]:
        return None
    return float(evaluation.smart[i]["E_propel"][-1] / evaluation.naive[i]["E_propel"][-1])


def _deciles(values: list[float]) -> list[float] | None:
    if len(values) < 2:
        return None
    return statistics.quantiles(values, n=10, method="inclusive")


PAIR_COLUMNS = (
    "pair",
    "start_x",
    "start_y",
    "goal_x",
    "goal_y",
    "outcome",
    "arrival_time",
    "E_propel_smart",
    "E_propel_naive",
    "energy_ratio",
    "return",
)


def pairs_csv(evaluation: Evaluation) -> str:
    """A row per origin-destination pair (:data:`PAIR_COLUMNS`); the energies and the arrival
    time are empty where the smart agent did not arrive (no naive twin to compare)."""
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(PAIR_COLUMNS)
    for i, ep in enumerate(evaluation.smart):
        arrived = ep["arrived"]
        writer.writerow(
            [
                i,
                *(f"{float(v):.6g}" for v in (*ep["start"], *ep["goal"])),
                ep["outcome"],
                f"{float(ep['time'][-1]):.6g}" if arrived else "",
                f"{float(ep['E_propel'][-1]):.6g}" if arrived else "",
                f"{float(evaluation.naive[i]['E_propel'][-1]):.6g}" if arrived else "",
                f"{energy_ratio(evaluation, i):.6g}" if arrived else "",
                f"{ep['return']:.6g}",
            ]
        )
    return text.getvalue()


# ------------------------------------------------------------------- evaluation in another flow
EVALUATION_OVERRIDES = ("flow.", "eval.")  # what an evaluation may change of a run's config


def parse_overrides(overrides: Sequence[str]) -> dict[str, Any]:
    """``key=value`` arguments (Hydra's syntax and types) as ``{key: value}``; only ``flow.*``
    (but ``flow.name``) and ``eval.*`` keys, one value each; a bad one is refused by name."""
    parser = OverridesParser.create()
    changes: dict[str, Any] = {}
    for text in overrides:
        try:
            (override,) = parser.parse_overrides([text])
        except HydraException:
            raise ConfigError(f"{text!r} is not allowed: an override key=value") from None
        key = override.key_or_group
        require(
            override.type == OverrideType.CHANGE and not override.is_sweep_override(),
            key,
            text.split("=", 1)[-1],
            "one value, as key=value (no +, ~ or sweeps)",
        )
        require(
            key.startswith(EVALUATION_OVERRIDES) and key != "flow.name",
            key,
            override.value(),
            "a flow.* (but flow.name) or eval.* field: the policy keeps its task and agent",
        )
        changes[key] = override.value()
    return changes


def overridden_config(cfg: schema.TrainConfig, changes: dict[str, Any]) -> schema.TrainConfig:
    """``cfg`` with ``changes`` (from :func:`parse_overrides`), type-checked against the schema
    and range-checked (:func:`migration.schema.validate`)."""
    node = OmegaConf.structured(cfg)
    for key, value in changes.items():
        try:
            OmegaConf.update(node, key, value, merge=True, force_add=False)
        except OmegaConfBaseException as error:
            reason = str(error).splitlines()[0]
            if "not in struct" in reason or "Key '" in reason:
                reason = f"not a field of the run's {key.split('.')[0]} config"
            raise ConfigError(f"{key}={value!r} is not allowed: {reason}") from None
    config = OmegaConf.to_object(node)
    schema.validate(config)
    return config


def evaluate_run(
    run_dir: str | Path, checkpoint: str | None = None, overrides: Sequence[str] = ()
) -> dict[str, Any]:
    """Evaluate a training run's checkpoint (default: the policy training ended on); write
    ``metrics.json`` and the figures into its evaluation folder, holding the folder's writer
    lock (:meth:`RunFolder.writer_lock`).

    ``overrides`` (``flow.*``, ``eval.*`` as ``key=value``, checked before any work) evaluate it
    in another flow or way, into ``eval-<overrides>/`` (``eval-flow.A=0.12/``), recorded in the
    metrics as ``evaluated_in`` beside the ``trained_flow``. With ``eval.pairs`` > 0 the
    evaluation is over that many held-out origin-destination pairs (:func:`evaluate_pairs`).
    """
    run = RunFolder(run_dir)
    trained = run.load_config()
    changes = parse_overrides(overrides)
    cfg = overridden_config(trained, changes) if changes else trained
    with run.writer_lock():
        final = run.final_checkpoint(trained)
        checkpoint = checkpoint or final
        out = run.eval_dir(checkpoint, final)
        if changes:
            out = out.with_name("-".join([out.name, *(t.replace(" ", "") for t in overrides)]))
        flow = build.make_flow(cfg.flow)
        if cfg.eval.pairs > 0:
            env = build.make_pairs_eval_env(cfg, flow)
            evaluation = evaluate_pairs(env, run.load_policy(cfg, env, checkpoint))
        else:
            env = build.make_eval_env(cfg, flow)
            evaluation = evaluate_actor(env, run.load_policy(cfg, env, checkpoint))
        extra = {"evaluated_in": changes, "trained_flow": asdict(trained.flow)} if changes else {}
        return write_evaluation(run, cfg, evaluation, out, checkpoint, extra)


def write_evaluation(
    run: RunFolder,
    cfg,
    evaluation: Evaluation,
    out: Path,
    checkpoint: str | None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``out/metrics.json`` (with the flow and the checkpoint evaluated, and ``extra``)
    and, unless ``eval.figures`` is off, the flow's figures into ``out``; an evaluation over
    origin-destination pairs writes ``out/pairs.csv`` and the figures of the pairs instead of
    the flow's. Return the metrics."""
    metrics = {"flow": asdict(cfg.flow), **evaluation.metrics, **(extra or {})}
    metrics["checkpoint"] = checkpoint
    write_json_atomic(run.metrics_json(out), metrics)
    over_pairs = "pairs" in evaluation.metrics
    if over_pairs:
        write_text_atomic(out / "pairs.csv", pairs_csv(evaluation))
    if not cfg.eval.figures:
        return metrics
    from migration import plots  # matplotlib takes 0.6 s to import: not at a training's start

    if over_pairs:
        ratios = [energy_ratio(evaluation, i) for i in range(len(evaluation.smart))]
        figures = plots.pairs_figures(evaluation.flow, evaluation.smart, evaluation.naive, ratios)
        plots.save_figures(out, figures)
        return metrics
    case = cases()[cfg.flow.name]
    if case.figures is not None:
        episodes = read_episodes(run.episodes_csv) if run.episodes_csv.is_file() else None
        case.figures(out, evaluation, episodes)
    return metrics


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.evaluate", description=__doc__)
    parser.add_argument("run_dir", help="a training run folder (holds .hydra/ and checkpoints/)")
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="evaluate in another flow or way: flow.* (but flow.name) and eval.* fields, e.g. "
        "flow.A=0.12 eval.pairs=100; into eval-<overrides>/",
    )
    parser.add_argument(
        "--checkpoint",
        choices=CHECKPOINTS,
        help="default: the policy training ended on (solved.pt if it stopped at the bar, "
        "else best.pt), evaluated into eval/; any other into eval-<name>/",
    )
    args = parser.parse_args(argv)
    try:
        metrics = evaluate_run(args.run_dir, args.checkpoint, args.overrides)
    except (FileNotFoundError, ValueError, FloatingPointError, RunFolderBusy) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    width = max(map(len, metrics))
    for key, value in metrics.items():
        print(f"{key:>{width}s}: {value}")


if __name__ == "__main__":
    main()
