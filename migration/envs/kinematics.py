"""The agents' kinematics over one decision interval: ``dx/dt = u_fluid(x, t) + u_propel``.

The policy acts every ``dt`` and ``u_propel`` holds over the interval; the position follows the
ODE with ``substeps`` steps of ``h = dt / substeps`` of an explicit Runge-Kutta scheme
(``euler``, the paper's step; ``midpoint``; ``rk4``). The total kinetic energy
``E_total = int 1/2 |u_agent|^2 dt`` is integrated as one more component of the same ODE, with
the same stages, so it is the integral along the path the agent takes; ``E_propel`` needs no
scheme (``u_propel`` is constant over the interval). :func:`quadrature` is the same scheme on
an integrand that does not depend on the state (the naive agent's energy along its straight
line): the nodes and weights of the scheme's stages, each sub-step.

Every function works on all N agents at once, one tensor operation per stage.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

Velocity = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (pos [N, 2], t [N, 1]) -> [N, 2]


@dataclass(frozen=True)
class Scheme:
    """An explicit Runge-Kutta scheme: stage times ``c``, stage weights ``a`` (lower
    triangular, row i for stage i) and the weights ``b`` of the step."""

    c: tuple[float, ...]
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]


SCHEMES = {
    "euler": Scheme(c=(0.0,), a=((),), b=(1.0,)),
    "midpoint": Scheme(c=(0.0, 0.5), a=((), (0.5,)), b=(0.0, 1.0)),
    "rk4": Scheme(
        c=(0.0, 0.5, 0.5, 1.0),
        a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
        b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    ),
}


def integrate(
    velocity: Velocity,
    inside: Callable[[torch.Tensor], torch.Tensor],
    pos: torch.Tensor,
    t: torch.Tensor,
    u_propel: torch.Tensor,
    dt: float,
    scheme: str = "euler",
    substeps: int = 1,
    u_fluid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Move N agents through one decision interval ``dt``.

    Args:
        velocity: the fluid velocity ``[N, 2]`` at positions ``[N, 2]`` and flow times ``[N, 1]``.
        inside: whether each of N positions ``[N, 2]`` lies in the domain, bool ``[N]``.
        pos: positions ``[N, 2]`` at the flow times ``t`` ``[N, 1]``.
        u_propel: ``[N, 2]``, constant over the interval.
        u_fluid: the fluid velocity at ``(pos, t)`` if already read (the first stage).

    Returns:
        the positions ``[N, 2]`` after ``dt``; ``int 1/2 |u_fluid + u_propel|^2`` over the
        interval ``[N, 1]``; whether each agent was outside the domain at the end of any
        sub-step but the last, bool ``[N]`` (a wall is hit where it is crossed, even if the path
        turns back before the interval ends; the end of the interval is the caller's to judge).
    """
    tableau = SCHEMES[scheme]
    h = dt / substeps
    energy = torch.zeros_like(t)
    left = torch.zeros(pos.shape[0], dtype=torch.bool, device=pos.device)
    for step in range(substeps):
        t0 = t + step * h
        slopes: list[torch.Tensor] = []
        for i, (c, row) in enumerate(zip(tableau.c, tableau.a, strict=True)):
            stage = pos
            for weight, slope in zip(row, slopes, strict=False):
                if weight:
                    stage = stage + (h * weight) * slope
            first = step == 0 and i == 0 and u_fluid is not None
            u = u_fluid if first else velocity(stage, t0 + c * h)
            slopes.append(u + u_propel)
        for weight, slope in zip(tableau.b, slopes, strict=True):
            if weight:
                pos = pos + (h * weight) * slope
                energy = energy + (h * weight) * 0.5 * slope.square().sum(-1, keepdim=True)
        if step < substeps - 1:  # the last sub-step's end is the step's, judged by the caller
            left = left | ~inside(pos)
    return pos, energy, left


def quadrature(
    integrand: Callable[[torch.Tensor], torch.Tensor],
    t: torch.Tensor,
    dt: float,
    scheme: str = "euler",
    substeps: int = 1,
) -> torch.Tensor:
    """``int_t^{t + dt} integrand(s) ds`` by the nodes and weights of ``scheme``, ``substeps``
    times: what :func:`integrate` gives for an integrand that does not depend on the state.

    Args:
        integrand: values ``[...]`` at times of the shape of ``t``.
        t: the start of each interval ``[...]``.
    """
    tableau = SCHEMES[scheme]
    h = dt / substeps
    total = torch.zeros_like(t)
    for step in range(substeps):
        for c, weight in zip(tableau.c, tableau.b, strict=True):
            if weight:
                total = total + integrand(t + (step + c) * h) * (h * weight)
    return total
