"""The lattice Boltzmann step: stream (with walls), then collide, flow and temperature.

The state between steps is the *post-collision* populations; one step reads every
population once at a shifted position and writes it once, the least memory traffic a
two-lattice scheme can have.

Two forms of the same physics:

* :func:`lbm_step` on ``[ny, nx]`` planes, streaming by slice-and-pad: the readable
  reference, also used to read the fields of a state;
* :func:`fused_step` on the flat haloed planes of :class:`PaddedLayout`, written into a
  second set of planes (the two are swapped between steps): the walls are first written
  into the halo (:mod:`migration.flows.lbm.halo`, over the few boundary nodes), then every
  streamed read is a plain offset load, and ``torch.compile`` turns the step into one short
  loop over the halo and one loop over the nodes with no masks (:class:`FusedStep`,
  :func:`fused_stepper`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import astuple, dataclass

import torch
from torch import Tensor

from migration.flows.lbm.boundaries import (
    anti_bounce_back,
    beyond_bottom_or_top,
    beyond_side_wall,
    bounce_back,
    either,
    node_indices,
)
from migration.flows.lbm.collision import collide_flow, collide_temperature, magic_rate
from migration.flows.lbm.halo import HaloLinks, fill_halos, halo_links
from migration.flows.lbm.layout import PaddedLayout
from migration.flows.lbm.stencils import D2Q5, D2Q9, POPULATIONS_PER_NODE
from migration.flows.lbm.streaming import shift
from migration.flows.lbm.units import LatticeUnits

Planes = Sequence[Tensor]
StepFn = Callable[[Planes, Planes, Tensor], tuple[list[Tensor], list[Tensor]]]

# Rates of the non-hydrodynamic D2Q9 moments. s_q = 1.2 (Lallemand & Luo 2000 use 1.2-1.9)
# damps the energy fluxes: with the TRT "magic" choice (1/s_nu - 1/2)(1/s_q - 1/2) = 3/16
# instead, s_q ~ 0.02 at Ra = 1e8 and the plume eruption from the conductive state blows up.
ENERGY_RATE = 1.0  # s_e = s_eps: bulk viscosity (1/s_e - 1/2)/3 = 1/6, damps sound waves
ENERGY_FLUX_RATE = 1.2  # s_q
# D2Q5: the TRT number (1/s_alpha - 1/2)(1/s_ghost - 1/2) = 1/4, stable for advection-diffusion.
TEMPERATURE_MAGIC = 1 / 4


@dataclass(frozen=True)
class StepParameters:
    """Every number the kernel needs, in lattice units; a tensor at run time (no recompiles)."""

    s_e: float
    s_eps: float
    s_q: float
    s_nu: float
    buoyancy: float  # g beta, lattice units, per unit of free-fall temperature
    s_alpha: float
    s_ghost: float
    t_hot: float  # bottom wall, free-fall temperature
    t_cold: float  # top wall

    @classmethod
    def from_units(cls, units: LatticeUnits) -> StepParameters:
        s_nu = 1.0 / units.tau_nu
        s_alpha = 1.0 / units.tau_alpha
        return cls(
            s_e=ENERGY_RATE,
            s_eps=ENERGY_RATE,
            s_q=ENERGY_FLUX_RATE,
            s_nu=s_nu,
            buoyancy=units.buoyancy_lu,
            s_alpha=s_alpha,
            s_ghost=magic_rate(s_alpha, TEMPERATURE_MAGIC),
            t_hot=0.5,
            t_cold=-0.5,
        )

    def as_tensor(self, dtype: torch.dtype, device: torch.device | str) -> Tensor:
        """Shape ``[9]``, in field order."""
        return torch.tensor(astuple(self), dtype=dtype, device=device)


def stream_flow(f_post: Planes) -> list[Tensor]:
    """Pull-stream the 9 flow populations ``[ny, nx]`` with no-slip bounce-back on all walls."""
    ny, nx = f_post[0].shape
    row, col = node_indices(ny, nx, f_post[0].device)
    out = []
    for i, (cx, cy) in enumerate(D2Q9.velocities):
        mask = either(beyond_side_wall(cx, col, nx), beyond_bottom_or_top(cy, row, ny))
        reflected = f_post[D2Q9.opposite[i]]
        out.append(bounce_back(shift(f_post[i], cx, cy), reflected, mask))
    return out


def stream_temperature(
    g_post: Planes, t_hot: Tensor | float, t_cold: Tensor | float
) -> list[Tensor]:
    """Pull-stream the 5 temperature populations: fixed bottom/top, adiabatic sides."""
    ny, nx = g_post[0].shape
    row, col = node_indices(ny, nx, g_post[0].device)
    out = []
    for i, (cx, cy) in enumerate(D2Q5.velocities):
        streamed = shift(g_post[i], cx, cy)
        reflected = g_post[D2Q5.opposite[i]]
        if cy != 0:  # the source is beyond the bottom (cy = 1) or the top (cy = -1)
            t_wall = t_hot if cy == 1 else t_cold
            wall = beyond_bottom_or_top(cy, row, ny)
            out.append(anti_bounce_back(streamed, reflected, wall, D2Q5.weights[i], t_wall))
        else:
            out.append(bounce_back(streamed, reflected, beyond_side_wall(cx, col, nx)))
    return out


def collide(f: Planes, g: Planes, params: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    """Both collisions, coupled: buoyancy from the temperature, advection by the velocity.

    Args:
        f, g: the 9 and 5 streamed (pre-collision) populations, any one shape each.
        params: :meth:`StepParameters.as_tensor`, ``[9]``.

    Returns:
        the 9 and 5 post-collision populations, same shape.
    """
    s_e, s_eps, s_q, s_nu, buoyancy, s_alpha, s_ghost, _, _ = params.unbind()
    temp = g[0] + g[1] + g[2] + g[3] + g[4]
    # Oberbeck-Boussinesq: F = rho0 g beta (T - T0) y_hat, with rho0 = 1 and T0 = 0.
    f_next, _, ux, uy = collide_flow(f, buoyancy * temp, s_e, s_eps, s_q, s_nu)
    g_next, _ = collide_temperature(g, ux, uy, s_alpha, s_ghost)
    return f_next, g_next


def lbm_step(f_post: Planes, g_post: Planes, params: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    """One time step of the coupled flow and temperature (reference form).

    Args:
        f_post: 9 post-collision flow populations ``f*_i - w_i``, each ``[ny, nx]``.
        g_post: 5 post-collision temperature populations, each ``[ny, nx]``.
        params: :meth:`StepParameters.as_tensor`, ``[9]``.

    Returns:
        the next post-collision ``(f_post, g_post)``, same shapes.
    """
    *_, t_hot, t_cold = params.unbind()
    f = stream_flow(f_post)
    g = stream_temperature(g_post, t_hot, t_cold)
    return collide(f, g, params)


def fused_step(
    state: Tensor,
    out: Planes,
    params: Tensor,
    links: HaloLinks,
    layout: PaddedLayout,
) -> None:
    """One time step on haloed planes: the walls into the halo of ``state``, then the loop
    over the nodes into ``out``.

    The same physics as :func:`lbm_step`, node for node. Once the walls are in the halo
    (:func:`migration.flows.lbm.halo.fill_halos`, a short loop over the halo nodes), every
    population is a plain pull and the loop over the nodes holds no mask. The halo of
    ``out`` is left to the step that reads it.

    Args:
        state: the 14 post-collision planes ``[14, size]`` (9 flow populations
            ``f*_i - w_i``, then 5 temperature populations), cells set; its halo is written.
        out: the 14 planes ``[size]`` (rows of another state) that receive the next
            post-collision cells over the span, whose halo columns get values the next
            halo fill overwrites.
        params: :meth:`StepParameters.as_tensor`, ``[9]``.
        links: :func:`migration.flows.lbm.halo.halo_links` of ``layout``.
        layout: the layout of every plane.
    """
    fill_halos(state, links, params[-2], params[-1])
    planes, q = state.unbind(), D2Q9.q
    f = [layout.pull(planes[i], cx, cy) for i, (cx, cy) in enumerate(D2Q9.velocities)]
    g = [layout.pull(planes[q + i], cx, cy) for i, (cx, cy) in enumerate(D2Q5.velocities)]
    f_next, g_next = collide(f, g, params)
    for plane, value in zip(out, [*f_next, *g_next], strict=True):
        layout.here(plane).copy_(value)


class FusedStep:
    """:func:`fused_step` on the states ``[14, size]`` of one lattice (their rows the 9 + 5
    haloed planes), compiled or eager.

    Args:
        layout, dtype, device: of every plane.
        compiled: run the step through ``torch.compile`` (a short loop over the halo
            nodes, then one loop over the nodes).
    """

    def __init__(
        self, layout: PaddedLayout, dtype: torch.dtype, device: torch.device, compiled: bool
    ):
        self.layout = layout
        self.links = halo_links(layout, dtype, device)
        self._step = (
            torch.compile(fused_step, dynamic=False, fullgraph=True) if compiled else fused_step
        )
        # The rows of the states written, by data pointer: the step takes the planes it writes
        # one by one (a state written as a whole would cost ``torch.compile`` a copy of it).
        self._rows: dict[int, tuple[Tensor, ...]] = {}

    def new_state(self, dtype: torch.dtype, device: torch.device | str) -> Tensor:
        """A zero state ``[14, size]``."""
        return torch.zeros(POPULATIONS_PER_NODE, self.layout.size, dtype=dtype, device=device)

    def __call__(self, state: Tensor, out: Tensor, params: Tensor) -> None:
        """Advance ``state`` ``[14, size]`` into ``out``, another state (see :func:`fused_step`)."""
        rows = self._rows.get(out.data_ptr())  # the cached rows keep that memory theirs
        if rows is None:
            if len(self._rows) > 3:  # states come and go in pairs: forget the older ones
                self._rows.clear()
            rows = self._rows[out.data_ptr()] = out.unbind()
        self._step(state, rows, params, self.links, self.layout)


_COMPILED: dict[tuple[tuple[int, int], torch.dtype, str], StepFn] = {}
_FUSED: dict[tuple[PaddedLayout, torch.dtype, str, bool], FusedStep] = {}


def compiled_step(shape: tuple[int, int], dtype: torch.dtype, device: torch.device) -> StepFn:
    """:func:`lbm_step` through ``torch.compile``, one compiled function per key."""
    key = (tuple(shape), dtype, str(device))
    if key not in _COMPILED:
        _COMPILED[key] = torch.compile(lbm_step, dynamic=False, fullgraph=True)
    return _COMPILED[key]


def fused_stepper(
    layout: PaddedLayout, dtype: torch.dtype, device: torch.device, compiled: bool = True
) -> FusedStep:
    """The :class:`FusedStep` of a lattice, one per key (compiled once per process)."""
    key = (layout, dtype, str(device), compiled)
    if key not in _FUSED:
        _FUSED[key] = FusedStep(layout, dtype, device, compiled)
    return _FUSED[key]
