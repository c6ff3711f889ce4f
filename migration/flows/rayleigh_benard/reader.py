"""A recorded Rayleigh-Benard flow: snapshots on disk, sampled in space and time.

The lattice Boltzmann solver is far too slow to run beside the agents, so the flow is run
once (``python -m migration.record``,
:func:`migration.flows.rayleigh_benard.producer.ensure_recording`) and its velocity and
temperature stored at a fixed interval; :class:`RecordedFlow` then reads any point at any
time of the recording, bilinearly in space and linearly in time.

:func:`read_recording` returns a recording's content only once its file matches the size,
checksum and key of its metadata (:mod:`migration.flows.rayleigh_benard.cache_files`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from migration.flows.base import Flow
from migration.flows.rayleigh_benard.cache_files import (
    CorruptRecording,
    check_key,
    read_metadata,
    read_verified,
)

HOT_WALL, COLD_WALL = 0.5, -0.5  # free-fall temperature of the bottom and top walls


def read_recording(path: Path, expected_key: dict[str, Any] | None = None) -> dict[str, Any]:
    """The verified content of recording ``path``: ``{"key", "times", "velocity", "temperature"}``.

    Raises:
        CorruptRecording: the file or its metadata is missing, corrupt or inconsistent.
        ConfigError: ``expected_key`` differs from the recording's key (names the field).
    """
    path = Path(path)
    meta = read_metadata(path)
    content = read_verified(path, meta["file"])
    if not isinstance(content, dict) or content.get("key") != meta["key"]:
        raise CorruptRecording(f"recording file {path} does not hold the key of its metadata")
    _check_content(content, path)
    if expected_key is not None:
        check_key(content["key"], expected_key, path)
    return content


def _check_content(content: dict[str, Any], path: Path) -> None:
    velocity, temperature, times = content["velocity"], content["temperature"], content["times"]
    s = times.shape[0]
    ok = (
        velocity.dim() == 4
        and velocity.shape[:2] == (s, 2)
        and temperature.shape == (s, *velocity.shape[2:])
        and s >= 2
    )
    if not ok:
        raise CorruptRecording(
            f"recording file {path} has inconsistent shapes: velocity {tuple(velocity.shape)}, "
            f"temperature {tuple(temperature.shape)}, times {tuple(times.shape)}"
        )


def load_recording(
    path: str | Path,
    velocity_scale: float = 1.0,
    device: str | torch.device = "cpu",
    expected_key: dict[str, Any] | None = None,
) -> RecordedFlow:
    """A :class:`RecordedFlow` from a verified recording file (see :func:`read_recording`)."""
    content = read_recording(Path(path), expected_key)
    flow = RecordedFlow(
        content["velocity"], content["temperature"], content["times"], velocity_scale
    )
    return flow.to(device)


def downsample(field: Tensor, factor: int) -> Tensor:
    """``[..., ny, nx]`` -> ``[..., ny/f, nx/f]``: the bilinear value at each coarse node.

    Coarse node ``J`` sits at ``(J + 1/2) f h`` (fine spacing ``h``), half-way between fine
    nodes ``f J + f/2 - 1`` and ``f J + f/2``: the mean of those 2 x 2 fine nodes.
    """
    if factor == 1:
        return field.clone()
    *_, ny, nx = field.shape
    blocks = field.unflatten(-1, (nx // factor, factor)).unflatten(-3, (ny // factor, factor))
    middle = slice(factor // 2 - 1, factor // 2 + 1)
    return blocks[..., middle, :, middle].mean(dim=(-3, -1))


# --------------------------------------------------------------------------------- flow
class RecordedFlow(Flow):
    """A flow read from ``S`` stored snapshots on a uniform grid of cell-centred nodes.

    Node ``(j, i)`` of an ``ny x nx`` snapshot sits at ``x = (i + 1/2) / ny``,
    ``y = (j + 1/2) / ny`` (free-fall lengths, ``H = 1``, ``L = nx / ny``); the no-slip walls
    lie half a node spacing beyond the outer nodes. Values are bilinear in space and linear in
    time (one trilinear ``grid_sample`` over ``(t, y, x)``) on the snapshots framed by one
    ring of ghost nodes that put the wall values on the walls: between a wall and the first
    node the velocity goes linearly to zero, the temperature linearly to +0.5 (bottom) or
    -0.5 (top), and it is constant (zero gradient) towards the adiabatic sides.

    Units: with ``velocity_scale = k`` the flow the caller sees is ``u(x, t) = k u_ff(x, k t)``
    and ``T(x, t) = T_ff(x, k t)``: velocities in a unit of ``U / k`` (``1/k`` times the
    free-fall velocity), times in a unit of ``k`` free-fall times. Lengths stay in ``H``.

    Time range: ``t`` must lie in ``[0, duration]`` (caller units, ``duration =
    recording duration / k``); a time beyond either end by more than ``1e-4 duration`` (more
    than the float rounding of accumulated time steps) raises ``ValueError``, and one within
    that margin reads the end snapshot. Positions outside the domain read the nearest wall
    point (zero velocity, the wall's temperature). Each of the N points reads its own time.

    Args:
        velocity: ``[S, 2, ny, nx]`` snapshots of ``(u, v)``, free-fall units (any float dtype).
        temperature: ``[S, ny, nx]`` snapshots of ``(T - T0) / dT``.
        times: ``[S]`` snapshot times, free-fall units: ``0, dt, 2 dt, ...`` (uniform).
        velocity_scale: ``k`` above.
    """

    def __init__(
        self,
        velocity: Tensor,
        temperature: Tensor,
        times: Tensor,
        velocity_scale: float = 1.0,
    ):
        super().__init__()
        snapshots, _, ny, nx = velocity.shape
        times = torch.as_tensor(times, dtype=torch.float64)
        if snapshots < 2 or times.shape != (snapshots,) or temperature.shape != (snapshots, ny, nx):
            raise ValueError(
                f"RecordedFlow needs >= 2 snapshots with velocity [S, 2, ny, nx], temperature "
                f"[S, ny, nx] and times [S]; got {tuple(velocity.shape)}, "
                f"{tuple(temperature.shape)}, {tuple(times.shape)}"
            )
        interval = float(times[1] - times[0])
        uniform = torch.allclose(times, interval * torch.arange(snapshots, dtype=torch.float64))
        if not (interval > 0 and uniform):
            raise ValueError("RecordedFlow needs snapshot times 0, dt, 2 dt, ... (uniform, dt > 0)")
        if not (math.isfinite(velocity_scale) and velocity_scale > 0):
            raise ValueError(f"velocity_scale={velocity_scale!r} must be a finite number > 0")
        self.height = 1.0
        self.length = nx / ny  # = Gamma
        self.node_spacing = 1.0 / ny  # free-fall lengths
        self.interval_ff = interval
        self.duration_ff = interval * (snapshots - 1)
        self.velocity_scale = float(velocity_scale)
        # [1, C, S, ny + 2, nx + 2] float32: channels first, time as the depth of grid_sample
        velocity_nodes = _framed_velocity(velocity)[None]
        self._max_speed_ff = _max_speed(velocity_nodes[0])
        self.register_buffer("velocity_nodes", velocity_nodes, persistent=False)
        self.register_buffer(
            "temperature_nodes", _framed_temperature(temperature)[None, None], persistent=False
        )

    # --- Flow interface --------------------------------------------------------------------
    @property
    def max_speed(self) -> float:
        """``k`` times the largest node speed over the recording: no interpolated |u| exceeds it."""
        return self.velocity_scale * self._max_speed_ff

    @property
    def duration(self) -> float:
        """The readable time span ``[0, duration]``, caller units (free-fall duration / k)."""
        return self.duration_ff / self.velocity_scale

    @property
    def interval(self) -> float:
        """Time between snapshots, caller units."""
        return self.interval_ff / self.velocity_scale

    @property
    def snapshots(self) -> int:
        return self.velocity_nodes.shape[2]

    def velocity(self, pos: Tensor, t: Tensor) -> Tensor:
        """``k u_ff(pos, k t)``: ``[N, 2]`` from positions ``[N, 2]`` and times ``[N]``."""
        return self.velocity_scale * self._sample(self.velocity_nodes, pos, t)

    def temperature(self, pos: Tensor, t: Tensor) -> Tensor:
        """``T_ff(pos, k t)`` ``[N]`` (in [-0.5, 0.5]) at positions ``[N, 2]``, times ``[N]``."""
        return self._sample(self.temperature_nodes, pos, t)[:, 0]

    # --- sampling -------------------------------------------------------------------------
    def _sample(self, nodes: Tensor, pos: Tensor, t: Tensor) -> Tensor:
        """Trilinear read of ``nodes`` ``[1, C, S, ny+2, nx+2]`` at N points: ``[N, C]``."""
        grid = self._grid(pos, t)  # [1, 1, 1, N, 3]
        values = F.grid_sample(nodes, grid, mode="bilinear", align_corners=True)  # [1,C,1,1,N]
        return values[0, :, 0, 0].transpose(0, 1).to(pos.dtype)

    def _grid(self, pos: Tensor, t: Tensor) -> Tensor:
        """grid_sample coordinates ``(x, y, t)`` in ``[-1, 1]``, ``[1, 1, 1, N, 3]`` float32."""
        time_ff = self._checked_time_ff(t)  # [N]
        x = pos[:, 0].float().clamp(0.0, self.length)
        y = pos[:, 1].float().clamp(0.0, self.height)
        _, _, snapshots, rows, cols = self.velocity_nodes.shape
        # framed node p sits at (p - 1/2) h: p = x / h + 1/2, and align_corners maps 0..n-1
        col = x / self.node_spacing + 0.5
        row = y / self.node_spacing + 0.5
        frame = time_ff / self.interval_ff
        grid = torch.stack(
            (
                2.0 * col / (cols - 1) - 1.0,
                2.0 * row / (rows - 1) - 1.0,
                2.0 * frame / (snapshots - 1) - 1.0,
            ),
            dim=-1,
        )
        return grid.view(1, 1, 1, -1, 3)

    def _checked_time_ff(self, t: Tensor) -> Tensor:
        """Free-fall times ``k t`` ``[N]`` float32; ValueError beyond ``[0, duration]``."""
        time_ff = self.velocity_scale * t.float()
        margin = 1e-4 * self.duration_ff
        if t.numel() and bool(((time_ff < -margin) | (time_ff > self.duration_ff + margin)).any()):
            low, high = float(t.min()), float(t.max())
            raise ValueError(
                f"RecordedFlow read at t in [{low:.6g}, {high:.6g}], outside the recording "
                f"[0, {self.duration:.6g}] (caller units, velocity_scale={self.velocity_scale:g})"
            )
        return time_ff.clamp(0.0, self.duration_ff)

    def extra_repr(self) -> str:
        _, _, snapshots, rows, cols = self.velocity_nodes.shape
        return (
            f"snapshots={snapshots}, nodes={rows - 2}x{cols - 2}, "
            f"duration_ff={self.duration_ff:g}, velocity_scale={self.velocity_scale:g}"
        )


def _max_speed(velocity_nodes: Tensor) -> float:
    """Largest ``|u|`` over the nodes of ``[2, S, ny+2, nx+2]``, snapshot by snapshot."""
    speed_squared = (velocity_nodes[0].square() + velocity_nodes[1].square()).amax(dim=(-2, -1))
    return float(speed_squared.max().sqrt())


def _framed_velocity(velocity: Tensor) -> Tensor:
    """``[S, 2, ny, nx]`` -> ``[2, S, ny+2, nx+2]`` float32, channels first; ghost nodes
    ``-u`` put ``u = 0`` on the no-slip walls."""
    framed = _frame(velocity.transpose(0, 1))
    _mirror(framed, dim=-1, bottom_wall=0.0, top_wall=0.0, odd=True)
    _mirror(framed, dim=-2, bottom_wall=0.0, top_wall=0.0, odd=True)
    return framed


def _framed_temperature(temperature: Tensor) -> Tensor:
    """``[S, ny, nx]`` -> ``[S, ny+2, nx+2]`` float32: ghosts ``2 T_wall - T`` at the bottom
    and top (the wall value on the wall), copies at the adiabatic sides (zero gradient)."""
    framed = _frame(temperature)
    _mirror(framed, dim=-1, bottom_wall=0.0, top_wall=0.0, odd=False)
    _mirror(framed, dim=-2, bottom_wall=HOT_WALL, top_wall=COLD_WALL, odd=True)
    return framed


def _frame(field: Tensor) -> Tensor:
    """A float32 ``[..., ny+2, nx+2]`` copy of ``field`` ``[..., ny, nx]``, ghost ring unset."""
    *lead, ny, nx = field.shape
    framed = torch.empty(*lead, ny + 2, nx + 2, dtype=torch.float32, device=field.device)
    framed[..., 1:-1, 1:-1] = field
    return framed


def _mirror(framed: Tensor, dim: int, bottom_wall: float, top_wall: float, odd: bool) -> None:
    """Fill the two ghost lines along ``dim``: ``2 wall - inner`` (odd) or ``inner`` (even)."""
    size = framed.shape[dim]
    for ghost, inner, wall in ((0, 1, bottom_wall), (size - 1, size - 2, top_wall)):
        values = framed.narrow(dim, inner, 1)
        framed.narrow(dim, ghost, 1).copy_(2.0 * wall - values if odd else values)
