"""The naive agent: straight from start to goal at constant ``u_agent`` (paper Sec. III)."""

from __future__ import annotations

import torch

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
    environment's rule: K = round(total_time / dt) steps, velocities at the start of each step.

    Args:
        start, goal: points ``[2]``.
        flow_time_offset: the flow is read at ``flow_time_offset + time`` (the smart agent's
            release time in a recorded flow).

    Returns:
        ``time`` ``[K+1]``, ``position`` ``[K+1, 2]``, ``fluid_velocity`` and
        ``propel_velocity`` ``[K, 2]``, cumulative ``E_propel`` and ``E_total`` ``[K+1]``.
    """
    steps = max(1, round(total_time / dt))
    time = torch.arange(steps + 1, dtype=start.dtype, device=start.device) * dt  # [K+1]
    u_agent = (goal - start) / (steps * dt)  # [2]
    position = start + time[:, None] * u_agent  # [K+1, 2]
    u_fluid = flow.velocity(position[:-1], flow_time_offset + time[:-1])  # [K, 2]
    u_propel = u_agent - u_fluid
    return trajectory_energies(time, position, u_fluid, u_propel, dt)


def trajectory_energies(
    time: torch.Tensor,
    position: torch.Tensor,
    u_fluid: torch.Tensor,
    u_propel: torch.Tensor,
    dt: float,
) -> dict[str, torch.Tensor]:
    """Add cumulative ``E_propel = int 1/2|u_propel|^2 dt`` and ``E_total = int 1/2|u_agent|^2 dt``.

    ``u_fluid``, ``u_propel`` ``[K, 2]`` hold during step k; the energies ``[K+1]`` start at 0.
    """
    zero = u_propel.new_zeros(1)
    e_propel = 0.5 * u_propel.square().sum(-1) * dt  # [K]
    e_total = 0.5 * (u_propel + u_fluid).square().sum(-1) * dt
    return {
        "time": time,
        "position": position,
        "fluid_velocity": u_fluid,
        "propel_velocity": u_propel,
        "E_propel": torch.cat([zero, e_propel.cumsum(0)]),
        "E_total": torch.cat([zero, e_total.cumsum(0)]),
    }
