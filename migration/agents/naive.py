"""The naive agent: straight from start to goal at constant ``u_agent`` (paper Sec. III)."""

from __future__ import annotations

import torch

from migration.envs.kinematics import quadrature
from migration.flows.base import Flow


def naive_trajectory(
    flow: Flow,
    start: torch.Tensor,
    goal: torch.Tensor,
    total_time: float,
    dt: float,
    flow_time_offset: float = 0.0,
) -> dict[str, torch.Tensor]:
    """Trajectory of the naive agent that takes ``total_time`` to go straight to the goal.

    ``u_agent = (goal - start) / total_time`` is constant, so ``u_propel = u_agent - u_fluid``
    along the line; it is not bounded (the paper compares energies only). Sampled with the
    environment's rule: K = round(total_time / dt) steps, velocities at the start of each step
    (the energies integrated as :func:`naive_trajectories` says).

    Args:
        start, goal: points ``[2]``.
        flow_time_offset: the flow is read at ``flow_time_offset + time`` (the smart agent's
            release time in a recorded flow).

    Returns:
        ``time`` ``[K+1]``, ``position`` ``[K+1, 2]``, ``fluid_velocity`` and
        ``propel_velocity`` ``[K, 2]``, cumulative ``E_propel`` and ``E_total`` ``[K+1]``.
    """
    (trajectory,) = naive_trajectories(
        flow, start[None], goal[None], [total_time], dt, [flow_time_offset]
    )
    return trajectory


def naive_trajectories(
    flow: Flow,
    starts: torch.Tensor,
    goals: torch.Tensor,
    total_times: list[float],
    dt: float,
    flow_time_offsets: list[float],
    integrator: str = "euler",
    substeps: int = 1,
) -> list[dict[str, torch.Tensor]]:
    """:func:`naive_trajectory` of M naive agents, starts and goals ``[M, 2]``, with the flow
    read once for all of them (the steps of each up to the longest, the rest not kept).

    The path is a straight line, exact; ``E_propel`` is integrated over each step with the
    nodes and weights of the smart agent's scheme (``integrator``, ``substeps``:
    :func:`migration.envs.kinematics.quadrature`), so that both agents' energies are integrals
    of the same accuracy; the default, the paper's step, reads the flow at each step's start."""
    steps = [max(1, round(t / dt)) for t in total_times]  # K_m
    longest = max(steps)
    time = torch.arange(longest + 1, dtype=starts.dtype, device=starts.device) * dt  # [K+1]
    count = torch.tensor(steps, dtype=starts.dtype, device=starts.device)  # [M]
    u_agent = (goals - starts) / (count[:, None] * dt)  # [M, 2]
    position = starts[:, None] + time[None, :, None] * u_agent[:, None]  # [M, K+1, 2]
    offsets = torch.tensor(flow_time_offsets, dtype=starts.dtype, device=starts.device)
    flow_time = offsets[:, None] + time[None, :-1]  # [M, K]
    u_fluid = flow.velocity(position[:, :-1].reshape(-1, 2), flow_time.reshape(-1))
    u_propel = u_agent[:, None] - u_fluid.reshape(len(steps), longest, 2)  # [M, K, 2]
    u_fluid = u_fluid.reshape(len(steps), longest, 2)
    time = time.expand(len(steps), longest + 1)
    e_propel = None
    if integrator != "euler" or substeps > 1:

        def power(s: torch.Tensor) -> torch.Tensor:  # 1/2 |u_propel|^2 at own times s [M, K]
            at = starts[:, None] + s[..., None] * u_agent[:, None]  # [M, K, 2]
            u = flow.velocity(at.reshape(-1, 2), (offsets[:, None] + s).reshape(-1))
            return 0.5 * (u_agent[:, None] - u.reshape(*s.shape, 2)).square().sum(-1)

        e_propel = quadrature(power, time[:, :-1], dt, integrator, substeps)  # [M, K]
    trajectories = trajectory_energies(time, position, u_fluid, u_propel, dt, e_propel)
    return episodes_of(trajectories, steps)


def trajectory_energies(
    time: torch.Tensor,
    position: torch.Tensor,
    u_fluid: torch.Tensor,
    u_propel: torch.Tensor,
    dt: float,
    e_propel: torch.Tensor | None = None,
    e_total: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Add cumulative ``E_propel = int 1/2|u_propel|^2 dt`` and ``E_total = int 1/2|u_agent|^2 dt``.

    ``u_fluid``, ``u_propel`` ``[..., K, 2]`` at the start of step k; the energies ``[..., K+1]``
    start at 0 (leading dimensions: trajectories of equal length, or padded ones that are then
    cut: :func:`episodes_of`). Each step's energies ``e_propel``, ``e_total`` ``[..., K]`` where
    given (integrated along the step), else the velocities at its start held over ``dt``.
    """
    zero = u_propel.new_zeros(*u_propel.shape[:-2], 1)
    if e_propel is None:
        e_propel = 0.5 * u_propel.square().sum(-1) * dt  # [..., K]
    if e_total is None:
        e_total = 0.5 * (u_propel + u_fluid).square().sum(-1) * dt
    return {
        "time": time,
        "position": position,
        "fluid_velocity": u_fluid,
        "propel_velocity": u_propel,
        "E_propel": torch.cat([zero, e_propel.cumsum(-1)], -1),
        "E_total": torch.cat([zero, e_total.cumsum(-1)], -1),
    }


def episodes_of(batch: dict[str, torch.Tensor], steps: list[int]) -> list[dict[str, torch.Tensor]]:
    """The M trajectories of :func:`trajectory_energies` of padded ones ``[M, K(+1), ...]``,
    each cut to its own ``steps[m]`` steps (views, not copies)."""
    per_step = ("fluid_velocity", "propel_velocity")  # [M, K, 2]; the others [M, K+1, ...]
    return [
        {key: value[m, : k + (key not in per_step)] for key, value in batch.items()}
        for m, k in enumerate(steps)
    ]
