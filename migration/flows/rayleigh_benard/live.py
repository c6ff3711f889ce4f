"""The Rayleigh-Benard solver as a live flow: agents ride it as it steps.

Every agent of an environment reads the one solver state of the moment (all agents share one
flow; their own times and release offsets do not select a state), and the environment moves
the solver on by its time step after each step (:meth:`Flow.advance`). Meant for a GPU, where
the solver keeps pace with the agents; on a CPU it is slow at the paper's resolution.

The current fields are read exactly as a recording's are (:class:`RecordedFlow` over two
copies of the current snapshot): bilinear in space on the stored nodes, zero velocity on the
walls, and in the agent's units ``u = k u_ff`` with ``k = velocity_scale``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from migration.flows.base import Flow
from migration.flows.lbm import RayleighBenardSolver
from migration.flows.rayleigh_benard.reader import RecordedFlow, downsample


class LiveFlow(Flow):
    """A live view of ``solver``, sampled at ``stored_resolution`` nodes across H.

    Args:
        solver: a solver, already spun up.
        velocity_scale: ``k``, the agent's velocity unit over the free-fall velocity.
        stored_resolution: nodes across H of the fields the agents read (a divisor of the
            solver's resolution, as for a recording).
    """

    def __init__(self, solver: RayleighBenardSolver, velocity_scale: float, stored_resolution: int):
        super().__init__()
        self.solver = solver
        self.velocity_scale = velocity_scale
        self.factor = solver.cfg.resolution // stored_resolution
        self.height, self.length = 1.0, solver.cfg.aspect_ratio
        self._now = self._snapshot()

    @property
    def max_speed(self) -> float:
        """``k`` times the free-fall velocity: the speed scale of the convection (its node
        speeds stay below it, 0.77 U at Ra = 1e8), fixed so the observation's scale is too."""
        return self.velocity_scale

    @property
    def time_ff(self) -> float:
        """The solver's time, free-fall units."""
        return self.solver.time_ff

    def advance(self, dt: float) -> None:
        """Step the solver on by ``dt`` (the agent's time unit) and read its new fields."""
        self.solver.advance_to(self.solver.time_ff + self.velocity_scale * dt)
        self._now = self._snapshot()

    def velocity(self, pos: Tensor, t: Tensor) -> Tensor:
        """``k u_ff`` ``[N, 2]`` of the current state at positions ``[N, 2]`` (``t`` unused)."""
        return self._now.velocity(pos, torch.zeros_like(t))

    def temperature(self, pos: Tensor, t: Tensor) -> Tensor:
        """The current temperature ``[N]`` at positions ``[N, 2]`` (``t`` unused)."""
        return self._now.temperature(pos, torch.zeros_like(t))

    def _snapshot(self) -> RecordedFlow:
        velocity = downsample(self.solver.velocity_ff(), self.factor)  # [2, ny, nx]
        temperature = downsample(self.solver.temperature(), self.factor)  # [ny, nx]
        return RecordedFlow(
            velocity.expand(2, *velocity.shape),
            temperature.expand(2, *temperature.shape),
            torch.tensor([0.0, 1.0]),
            self.velocity_scale,
        )
