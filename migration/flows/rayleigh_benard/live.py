"""The Rayleigh-Benard solver as a live flow: agents ride it as it steps.

A :class:`LiveFlow` is a recording made as it is read: it keeps the solver's fields every
``flow.interval`` free-fall times from the state it starts from (the cached end of the
spin-up), exactly at the times a recording of the same config stores them (snapshot ``s`` at
``spinup + s interval`` of the solver), and steps the solver on whenever an agent reads a time
it has not reached. It reads them as :class:`RecordedFlow` reads a recording (bilinear in space
on the stored nodes, linear in time between snapshots, zero velocity on the walls, in the
agent's units ``u = k u_ff(x, k t)``), so every agent reads its own flow time, its release
offset plus its clock, and a naive agent integrated after the smart one reads the same
evolving flow. Meant for a GPU, where the solver keeps pace with the agents; on a CPU it is
slow at the paper's resolution.

- ``advance(dt)`` moves the flow's clock, the flow time at which an agent released now starts
  reading (:attr:`clock`): the training environment releases its agents at the clock plus
  their drawn offset, so they ride the flow as it goes on; an environment with fixed release
  offsets (validation, test) reads those flow times from the start state, whatever the clock.
- :meth:`replica` is a flow of its own on a second solver started from the same saved state:
  the evaluations ride it, not the training's solver, and read the same flow every time.
- The observation's speed scale, :attr:`max_speed`, is the recorded flow's: ``k`` times the
  largest node speed of the recording of the same config where its metadata is in the cache
  (or beside ``flow.recording_path``), else of the state the flow starts from.
- Memory: every snapshot read so far is kept (float32, 1 MB per free-fall time at the
  default 64 x 128 stored nodes).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import torch
from torch import Tensor

from migration.flows.lbm import RayleighBenardSolver
from migration.flows.rayleigh_benard.cache_files import metadata_path, recording_name
from migration.flows.rayleigh_benard.reader import (
    RecordedFlow,
    _framed_temperature,
    _framed_velocity,
    downsample,
)


class LiveFlow(RecordedFlow):
    """A live view of ``solver``, sampled at ``stored_resolution`` nodes across H.

    Args:
        solver: a solver at the end of its spin-up (``solver.cfg``: the recorded flow's config,
            with ``spinup`` and ``interval``), the state flow time 0 is.
        velocity_scale: ``k``, the free-fall velocity in the agent's velocity unit ``U / k``.
        stored_resolution: nodes across H of the fields the agents read (a divisor of the
            solver's resolution, as for a recording).
        max_speed_ff: the observation's speed scale, free-fall units; None: the recording's
            (:func:`recorded_max_speed`).
    """

    def __init__(
        self,
        solver: RayleighBenardSolver,
        velocity_scale: float,
        stored_resolution: int,
        max_speed_ff: float | None = None,
    ):
        self.factor = solver.cfg.resolution // stored_resolution
        velocity, temperature = self._fields(solver)  # [2, ny, nx], [ny, nx]
        interval = float(solver.cfg.interval)
        super().__init__(
            velocity.expand(2, *velocity.shape),
            temperature.expand(2, *temperature.shape),
            torch.tensor([0.0, interval], dtype=torch.float64),  # as a recording's times
            velocity_scale,
        )
        self.solver = solver
        self.stored_resolution = stored_resolution
        self.start_state = solver.state_dict()  # what a replica starts from
        self.count = 1  # snapshots taken; the buffers hold room for more
        self.clock = 0.0  # agent units: where an agent released now starts reading
        if max_speed_ff is None:
            max_speed_ff = recorded_max_speed(solver.cfg, self._max_speed_ff)
        self._max_speed_ff = max_speed_ff

    # --- Flow interface --------------------------------------------------------------------
    @property
    def time_ff(self) -> float:
        """The solver's time, free-fall units."""
        return self.solver.time_ff

    @property
    def duration(self) -> float:
        """The flow time read so far (agent units); the flow goes on beyond it when read."""
        return (self.count - 1) * self.interval

    def advance(self, dt: float) -> None:
        """Move the clock on by ``dt`` (the agent's time unit): the environment's step."""
        self.clock += dt

    def replica(self) -> LiveFlow:
        """A live flow of its own: a second solver from the same start state, the same
        observation scale."""
        solver = RayleighBenardSolver(self.solver.cfg)
        solver.load_state_dict(self.start_state)
        flow = LiveFlow(solver, self.velocity_scale, self.stored_resolution, self._max_speed_ff)
        return flow.to(self.velocity_nodes.device)

    def velocity(self, pos: Tensor, t: Tensor) -> Tensor:
        """``k u_ff(pos, k t)`` ``[N, 2]`` at positions ``[N, 2]``, flow times ``t`` ``[N]``."""
        self._record_for(t)
        return super().velocity(pos, t)

    def temperature(self, pos: Tensor, t: Tensor) -> Tensor:
        """``T_ff(pos, k t)`` ``[N]`` at positions ``[N, 2]``, flow times ``t`` ``[N]``."""
        self._record_for(t)
        return super().temperature(pos, t)

    # --- the snapshots -------------------------------------------------------------------
    def _record_for(self, t: Tensor) -> None:
        """Step the solver on until the flow times ``t`` ``[N]`` (agent units) are recorded:
        up to the snapshot after the latest (before the buffers are read)."""
        if t.numel():
            latest_ff = self.velocity_scale * float(t.max())
            self._record_to(max(0, math.floor(latest_ff / self.interval_ff)) + 1)

    def _checked_time_ff(self, t: Tensor) -> Tensor:
        """Free-fall times ``k t`` ``[N]`` float32 (recorded: :meth:`_record_for`); ValueError
        before the start."""
        time_ff = self.velocity_scale * t.float()
        if t.numel() and bool((time_ff < -1e-4 * self.interval_ff).any()):
            raise ValueError(f"LiveFlow read at t = {float(t.min()):.6g}, before its start 0")
        return time_ff.clamp(min=0.0)

    def _record_to(self, last: int) -> None:
        """Take snapshots up to number ``last`` (at ``spinup + last interval`` of the solver),
        growing the buffers (twice their size) where they are full."""
        cfg = self.solver.cfg
        while self.count <= last:
            if self.count == self.velocity_nodes.shape[2]:
                self.velocity_nodes = _doubled(self.velocity_nodes)
                self.temperature_nodes = _doubled(self.temperature_nodes)
            self.solver.advance_to(cfg.spinup + self.count * cfg.interval)
            velocity, temperature = self._fields(self.solver)
            device = self.velocity_nodes.device
            self.velocity_nodes[0, :, self.count] = _framed_velocity(velocity[None])[:, 0].to(
                device
            )
            self.temperature_nodes[0, 0, self.count] = _framed_temperature(temperature[None])[0].to(
                device
            )
            self.count += 1

    def _fields(self, solver: RayleighBenardSolver) -> tuple[Tensor, Tensor]:
        """The solver's velocity ``[2, ny, nx]`` and temperature ``[ny, nx]`` now, free-fall
        units, on the stored nodes (float32)."""
        velocity = downsample(solver.velocity_ff().float(), self.factor)
        return velocity, downsample(solver.temperature().float(), self.factor)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, live, snapshots_taken={self.count}, clock={self.clock:g}"


def _doubled(nodes: Tensor) -> Tensor:
    """``[1, C, S, ny, nx]`` -> ``[1, C, 2 S, ny, nx]``, the new half zero."""
    return torch.cat([nodes, torch.zeros_like(nodes)], dim=2)


def recorded_max_speed(cfg, fallback: float) -> float:
    """The largest node speed (free-fall units) of the recording of ``cfg`` from its metadata:
    beside ``cfg.recording_path``, or in ``cfg.cache_dir``; ``fallback``, with a warning, where
    there is none."""
    if cfg.recording_path:
        meta = metadata_path(Path(cfg.recording_path))
    else:
        meta = Path(cfg.cache_dir) / f"{recording_name(cfg)}.json"
    try:
        return float(json.loads(meta.read_text())["max_speed"])
    except (OSError, ValueError, KeyError, TypeError):
        print(
            f"warning: no recording metadata {meta} to scale the live flow's observations as "
            f"the recorded flow's; scaled by the start state's largest node speed {fallback:.3g}",
            file=sys.stderr,
        )
        return fallback
