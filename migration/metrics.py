"""The metrics of a policy's evaluation episodes against the naive agent: energies, the energy
ratio, arrival, the angle correlations of paper eq. 9, the ``solved`` bar, and the table of an
evaluation over origin-destination pairs. The episodes come from :mod:`migration.rollouts`."""

from __future__ import annotations

import csv
import io
import math
import statistics
from dataclasses import dataclass
from typing import Any

import torch
from torch.nn.utils.rnn import pad_sequence

from migration.agents.naive import naive_trajectories
from migration.envs import MigrationEnv
from migration.flows import Flow

Trajectory = dict[str, Any]  # see migration.rollouts.rollout_smart and naive_trajectory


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
    steps = torch.tensor([len(u_fluid)])
    references = None if reference is None else reference[None]
    return float(angle_correlations(u_propel[None], u_fluid[None], steps, references)[0])


def angle_correlations(
    u_propel: torch.Tensor,
    u_fluid: torch.Tensor,
    steps: torch.Tensor,
    references: torch.Tensor | None = None,
) -> torch.Tensor:
    """:func:`angle_correlation` of M trajectories at once: velocities ``[M, K, 2]`` of which
    the first ``steps[m]`` are trajectory m's, directions ``references`` ``[M, 2]`` (None: +x);
    ``[M]`` float64, NaN where an angle series has no spread."""
    if references is None:
        references = u_fluid.new_tensor([1.0, 0.0]).expand(len(u_fluid), 2)
    ref = references.to(u_fluid)[:, None]  # [M, 1, 2]
    valid = _valid(steps, u_fluid)  # [M, K]

    def angle_from_reference(u: torch.Tensor) -> torch.Tensor:  # [M, K], in (-pi, pi]
        cross = ref[..., 0] * u[..., 1] - ref[..., 1] * u[..., 0]
        along = ref[..., 0] * u[..., 0] + ref[..., 1] * u[..., 1]
        return torch.atan2(cross, along).double()

    def deviation(theta: torch.Tensor) -> torch.Tensor:  # from the mean over the valid steps
        mean = (theta * valid).sum(1, keepdim=True) / valid.sum(1, keepdim=True)
        return (theta - mean) * valid

    dp, df = deviation(angle_from_reference(u_propel)), deviation(angle_from_reference(u_fluid))
    count = valid.sum(1)
    denom = (dp.square().sum(1) / count).sqrt() * (df.square().sum(1) / count).sqrt()
    return torch.where(denom > 0, (dp * df).sum(1) / count / denom, torch.nan)


def circular_correlation(u_propel: torch.Tensor, u_fluid: torch.Tensor) -> float:
    """Circular correlation of theta_propel and theta_fluid (Jammalamadaka & SenGupta 2001).

    ``sum sin(a - a_bar) sin(b - b_bar) / sqrt(sum sin^2(a - a_bar) sum sin^2(b - b_bar))``
    with ``a_bar``, ``b_bar`` the circular means: it depends on no reference direction, is
    +1 for identical angle series, -1 for mirrored ones, unchanged when both are rotated.

    Args:
        u_propel, u_fluid: velocities ``[K, 2]``.
    """
    steps = torch.tensor([len(u_fluid)])
    return float(circular_correlations(u_propel[None], u_fluid[None], steps)[0])


def circular_correlations(
    u_propel: torch.Tensor, u_fluid: torch.Tensor, steps: torch.Tensor
) -> torch.Tensor:
    """:func:`circular_correlation` of M trajectories at once (shapes as
    :func:`angle_correlations`); ``[M]`` float64."""
    valid = _valid(steps, u_fluid)  # [M, K]

    def sine_deviation(u: torch.Tensor) -> torch.Tensor:  # sin(a - a_bar) on the valid steps
        a = torch.atan2(u[..., 1], u[..., 0]).double()
        mean = torch.atan2((a.sin() * valid).sum(1), (a.cos() * valid).sum(1))  # [M]
        return torch.sin(a - mean[:, None]) * valid

    sa, sb = sine_deviation(u_propel), sine_deviation(u_fluid)
    denom = (sa.square().sum(1) * sb.square().sum(1)).sqrt()
    return torch.where(denom > 0, (sa * sb).sum(1) / denom, torch.nan)


def _valid(steps: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``[M, K]`` float64 on the device of ``like`` (velocities ``[M, K, 2]``): 1 on the first
    ``steps[m]`` steps of row m, else 0."""
    k = torch.arange(like.shape[1], device=like.device)
    return (k < steps.to(like.device)[:, None]).double()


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


def evaluation_of(env: MigrationEnv, smart: list[Trajectory]) -> Evaluation:
    """The :class:`Evaluation` of the smart episodes ``smart`` (from :func:`rollout_smart` in
    ``env``): their naive twins and the metrics over them."""
    if not all(ep["action_finite"] for ep in smart):
        raise FloatingPointError("the policy produced NaN or infinite actions; no metrics written")
    naive = naive_trajectories(
        env.flow,
        torch.stack([ep["start"] for ep in smart]),
        torch.stack([ep["goal"] for ep in smart]),
        [float(ep["time"][-1]) for ep in smart],
        env.task.dt,
        [ep["release_time"] for ep in smart],
        env.task.integrator,
        env.task.substeps,
    )
    arrived = [i for i, ep in enumerate(smart) if ep["arrived"]]

    def final(trajectories: list[Trajectory], key: str) -> list[float]:
        return [float(trajectories[i][key][-1]) for i in arrived]

    ratios = [
        s / n for s, n in zip(final(smart, "E_propel"), final(naive, "E_propel"), strict=True)
    ]
    # the episodes' velocities [M, K, 2] padded to the longest, and their steps [M]
    u_propel = pad_sequence([ep["propel_velocity"] for ep in smart], batch_first=True)
    u_fluid = pad_sequence([ep["fluid_velocity"] for ep in smart], batch_first=True)
    steps = torch.tensor([len(ep["fluid_velocity"]) for ep in smart])
    headings = torch.stack([heading(ep) for ep in smart])  # [M, 2]: the reference of eq. 9
    correlations = angle_correlations(u_propel, u_fluid, steps, headings).tolist()
    lab_frame = angle_correlations(u_propel, u_fluid, steps).tolist()
    circular = circular_correlations(u_propel, u_fluid, steps).tolist()
    metrics = {
        "episodes": len(smart),
        "success_rate": len(arrived) / len(smart),
        "arrival_time": _mean(final(smart, "time")),
        "arrival_time_median": _median(final(smart, "time")),
        "E_propel_smart": _mean(final(smart, "E_propel")),
        "E_propel_naive": _mean(final(naive, "E_propel")),
        "energy_ratio": _mean(ratios),
        "energy_ratio_median": _median(ratios),
        "energy_ratio_quartiles": _quartiles(ratios),
        "E_total_smart": _mean(final(smart, "E_total")),
        "E_total_naive": _mean(final(naive, "E_total")),
        "angle_correlation": _mean(correlations),
        "angle_correlation_median": _median(correlations),
        "angle_correlation_lab_frame": _mean(lab_frame),
        "angle_correlation_circular": _mean(circular),
        "return": _mean([ep["return"] for ep in smart]),
        "outcomes": [ep["outcome"] for ep in smart],
        "release_times": [ep["release_time"] for ep in smart],
        "starts": [ep["start"].tolist() for ep in smart],
    }
    best = max(smart, key=lambda ep: ep["return"])  # Evaluation.best, drawn with its own points
    start, goal = tuple(best["start"].tolist()), tuple(best["goal"].tolist())
    return Evaluation(env.flow, start, goal, smart, naive, metrics)


def heading(episode: Trajectory) -> torch.Tensor:
    """The direction ``[2]`` from an episode's start to its goal (the reference of eq. 9)."""
    return episode["goal"] - episode["start"]


def _mean(values: list[float]) -> float | None:
    return float(sum(values) / len(values)) if values else None


def _median(values: list[float]) -> float | None:
    """The median of the finite ``values`` (a correlation of a still agent is NaN); None if
    there are none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(statistics.median(finite)) if finite else None


def _quartiles(values: list[float]) -> list[float] | None:
    if len(values) < 2:
        return [values[0], values[0]] if values else None
    q1, _, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return [q1, q3]


def is_solved(metrics: dict[str, Any], solved) -> bool:
    """Whether an evaluation meets the bar of ``solved`` (a :class:`SolvedConfig`): enough of
    its episodes arrive, and the medians over them of the arrival time, the energy ratio (over
    the episodes that arrived) and the angle correlation are in bounds."""
    if not metrics["success_rate"] or metrics["success_rate"] < solved.min_success_rate:
        return False
    correlation = metrics["angle_correlation_median"]
    return (
        metrics["energy_ratio_median"] <= solved.max_energy_ratio
        and correlation is not None
        and correlation >= solved.min_angle_correlation
        and metrics["arrival_time_median"] <= solved.max_arrival_time
    )


def add_pair_metrics(evaluation: Evaluation) -> None:
    """Add the metrics of an evaluation over origin-destination pairs to its metrics:
    ``pairs``, the share where the smart agent spent less than the naive one, the spread of the
    arrival times and energy ratios."""
    arrived = [i for i, ep in enumerate(evaluation.smart) if ep["arrived"]]
    times = [float(evaluation.smart[i]["time"][-1]) for i in arrived]
    ratios = [energy_ratio(evaluation, i) for i in arrived]
    evaluation.metrics.update(
        pairs=len(evaluation.smart),
        smart_cheaper_share=_mean([float(r < 1) for r in ratios]),
        arrival_time_quartiles=_quartiles(times),
        energy_ratio_deciles=_deciles(ratios),
    )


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
