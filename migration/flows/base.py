"""The interface every flow offers to the environment."""

from __future__ import annotations

import torch
from torch import nn


class Flow(nn.Module):
    """A 2D flow on the rectangle ``[0, length] x [0, height]``.

    Subclasses implement :meth:`velocity`; a flow with a temperature field also overrides
    :meth:`temperature`. All positions, times and velocities are in the flow's own
    non-dimensional units (for Rayleigh-Benard: free-fall units).
    """

    length: float = 1.0
    height: float = 1.0

    @property
    def period(self) -> float | None:
        """The flow's period in time, for a time-periodic flow; None otherwise."""
        return None

    @property
    def max_speed(self) -> float:
        """An upper bound of |u| over space and time, used to normalise observations."""
        raise NotImplementedError

    def velocity(self, pos: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Fluid velocity at N points.

        Args:
            pos: positions, shape ``[N, 2]`` (x, y).
            t: times, shape ``[N]``.

        Returns:
            velocity ``(u, v)``, shape ``[N, 2]``, same dtype and device as ``pos``.
        """
        raise NotImplementedError

    def temperature(self, pos: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Fluid temperature at N points, shape ``[N]``; flows without one have none."""
        raise NotImplementedError(f"{type(self).__name__} has no temperature field")

    # The flow time at which an agent released now starts reading (added to its drawn release
    # offset): 0 for a flow given as a function of time; a live flow's moves with advance().
    clock: float = 0.0

    def advance(self, dt: float) -> None:
        """Move a flow that evolves by itself (a live solver) on by ``dt``, once per step of
        the agents; a flow given as a function of time ignores it."""

    def replica(self) -> Flow:
        """The flow for another environment to read: this one, for a flow given as a function
        of time; a live flow's own second solver from the same start state, so that an
        evaluation does not step the training's solver."""
        return self

    def inside(self, pos: torch.Tensor) -> torch.Tensor:
        """Whether each of N positions ``[N, 2]`` lies in the closed domain; bool ``[N]``."""
        x, y = pos.unbind(-1)
        return (x >= 0) & (x <= self.length) & (y >= 0) & (y <= self.height)
