"""Finite-time Lyapunov exponents of a flow (Shadden, Lekien & Marsden 2005).

Fluid particles released on a regular grid at time ``t0`` are advected for a time ``tau``
(fourth-order Runge-Kutta, all particles of all release times as one batch); the flow map
``phi(x0) = x(t0 + tau)`` is differentiated on the grid by central differences, ``J = d phi /
d x0`` (``[2, 2]`` at every node), and

    sigma(x0, t0, tau) = ln sqrt(lambda_max(J^T J)) / |tau|

with ``lambda_max`` the largest eigenvalue of the Cauchy-Green tensor ``J^T J``. Ridges of the
forward field (``tau > 0``) are the repelling Lagrangian coherent structures, those of the
backward field (``tau < 0``) the attracting ones. Physics only: nothing here knows of agents.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from migration.flows.base import Flow


@dataclass
class FTLEField:
    """FTLE on the nodes ``x`` ``[nx]`` by ``y`` ``[ny]`` (the domain's edges included) for
    each release time ``t0`` ``[F]``: ``forward`` and ``backward`` ``[F, ny, nx]`` in 1 / time,
    NaN where the window leaves the flow's time span (a recording's)."""

    x: torch.Tensor
    y: torch.Tensor
    t0: torch.Tensor
    horizon: float
    forward: torch.Tensor
    backward: torch.Tensor


def advect(flow: Flow, pos: torch.Tensor, t: torch.Tensor, duration: float, steps: int):
    """Positions ``[P, 2]`` of particles at ``pos`` ``[P, 2]`` at times ``t`` ``[P]`` after
    ``duration`` (negative: backward in time) by ``steps`` steps of RK4 of ``dx/dt = u(x, t)``."""
    h = duration / steps
    for _ in range(steps):
        k1 = flow.velocity(pos, t)
        k2 = flow.velocity(pos + 0.5 * h * k1, t + 0.5 * h)
        k3 = flow.velocity(pos + 0.5 * h * k2, t + 0.5 * h)
        k4 = flow.velocity(pos + h * k3, t + h)
        pos = pos + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        t = t + h
    return pos


def ftle(final: torch.Tensor, dx: float, dy: float, duration: float) -> torch.Tensor:
    """FTLE ``[F, ny, nx]`` from the flow map's values ``final`` ``[F, ny, nx, 2]`` on a grid of
    spacings ``dx``, ``dy`` over ``|duration|`` (central differences inside, one-sided at the
    edges)."""
    dxdx, dxdy = _gradient(final[..., 0], dx, dy)  # d phi_x / d x0, d phi_x / d y0
    dydx, dydy = _gradient(final[..., 1], dx, dy)
    # Cauchy-Green C = J^T J, J = [[dxdx, dxdy], [dydx, dydy]]
    c11 = dxdx.square() + dydx.square()
    c22 = dxdy.square() + dydy.square()
    c12 = dxdx * dxdy + dydx * dydy
    half_trace = 0.5 * (c11 + c22)
    largest = half_trace + (half_trace.square() - (c11 * c22 - c12.square())).clamp(min=0).sqrt()
    return 0.5 * largest.clamp(min=1e-30).log() / abs(duration)


def _gradient(field: torch.Tensor, dx: float, dy: float) -> tuple[torch.Tensor, torch.Tensor]:
    """d/dx, d/dy of ``[F, ny, nx]``."""
    d_dy, d_dx = torch.gradient(field, spacing=(dy, dx), dim=(-2, -1))
    return d_dx, d_dy


def ftle_field(
    flow: Flow,
    t0: Sequence[float],
    horizon: float,
    nx: int = 129,
    step: float | None = None,
) -> FTLEField:
    """Forward and backward FTLE of ``flow`` over ``horizon`` (> 0) from each release time of
    ``t0``, on ``nx`` nodes across the length and as many per unit length up (the edges
    included). RK4 steps of at most ``step`` (default ``horizon / 100``). A flow of finite
    ``duration`` (a recording) gets NaN where a window leaves ``[0, duration]``."""
    if not (math.isfinite(horizon) and horizon > 0):
        raise ValueError(f"horizon={horizon!r} is not allowed: a finite time > 0")
    if nx < 3:
        raise ValueError(f"nx={nx!r} is not allowed: at least 3 nodes")
    ny = max(3, round((nx - 1) * flow.height / flow.length) + 1)
    xs = torch.linspace(0, flow.length, nx)
    ys = torch.linspace(0, flow.height, ny)
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    nodes = torch.stack([grid_x.flatten(), grid_y.flatten()], -1)  # [P, 2]
    starts = torch.tensor(list(t0), dtype=torch.float32)  # [F]
    steps = max(1, math.ceil(horizon / (step or horizon / 100)))
    end = getattr(flow, "duration", None)
    fields = {}
    with torch.no_grad():
        for name, sign in (("forward", 1.0), ("backward", -1.0)):
            if end is None:
                valid = torch.ones(len(starts), dtype=torch.bool)
            else:
                valid = (starts + sign * horizon >= -1e-6) & (starts + sign * horizon <= end + 1e-6)
            out = torch.full((len(starts), ny, nx), math.nan)
            if valid.any():
                chosen = starts[valid]
                pos = nodes.repeat(len(chosen), 1)  # [F' P, 2]
                times = chosen.repeat_interleave(len(nodes))  # [F' P]
                final = advect(flow, pos, times, sign * horizon, steps)
                final = final.view(len(chosen), ny, nx, 2)
                out[valid] = ftle(final, float(xs[1] - xs[0]), float(ys[1] - ys[0]), horizon)
            fields[name] = out
    return FTLEField(xs, ys, starts, horizon, fields["forward"], fields["backward"])
