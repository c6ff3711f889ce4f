"""Observables of a Rayleigh-Benard state, in free-fall units.

Fields are ``[ny, nx]`` (row ``j`` at height ``y = (j + 1/2) / ny``, column ``i`` at
``x = (i + 1/2) / ny``); temperatures are ``(T - T0) / dT`` in ``[-0.5, 0.5]``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

T_HOT = 0.5  # bottom wall
T_COLD = -0.5  # top wall


def wall_gradient(temp: Tensor, t_wall: float, dy: float) -> Tensor:
    """``dT/dn`` into the fluid at a wall half a node below row 0, per column ``[nx]``.

    Second order, from the quadratic through the wall value and the first two rows
    (at ``dy/2`` and ``3 dy/2``): ``dT/dn = (9 (T1 - Tw) - (T2 - Tw)) / (3 dy)``.
    """
    return (9.0 * (temp[0] - t_wall) - (temp[1] - t_wall)) / (3.0 * dy)


def nusselt(temp: Tensor, uy_ff: Tensor, ra: float, pr: float) -> dict[str, float]:
    """Nusselt number three ways.

    Args:
        temp: temperature ``[ny, nx]``, free-fall units.
        uy_ff: vertical velocity ``[ny, nx]``, free-fall units.
        ra, pr: Rayleigh and Prandtl numbers.

    Returns:
        ``hot``: ``-<dT/dy>`` at the bottom wall; ``cold``: the same at the top wall;
        ``volume``: ``<sqrt(Ra Pr) v T - dT/dy>_V = 1 + sqrt(Ra Pr) <v T>_V`` (the
        volume mean of ``dT/dy`` is ``(T_cold - T_hot) / H = -1``).
    """
    dy = 1.0 / temp.shape[0]
    hot = -wall_gradient(temp, T_HOT, dy).mean()
    cold = wall_gradient(temp.flip(0), T_COLD, dy).mean()  # n points down: -dT/dy = dT/dn
    volume = 1.0 + math.sqrt(ra * pr) * (uy_ff * temp).mean()
    return {"hot": float(hot), "cold": float(cold), "volume": float(volume)}


def wall_flux_nusselt(
    leaving_bottom: Tensor,
    leaving_top: Tensor,
    weight: float,
    alpha_lu: float,
    height_lu: float,
) -> dict[str, float]:
    """Nusselt numbers from the heat the lattice exchanges through the walls in one step.

    At an anti-bounce-back wall the population entering the fluid is
    ``2 w T_wall - g*_out``, so the net heat into the fluid through the bottom link of a
    node is ``2 w T_hot - 2 g*_down`` and out through the top ``2 g*_up - 2 w T_cold``
    (lattice units, per node and step). Collision conserves ``T`` and the side walls pass
    nothing, so these are exactly the rates at which the cell's heat content changes:
    their time averages balance in a statistically steady state.

    Args:
        leaving_bottom: post-collision ``g*`` of the downward population in row 0, ``[nx]``.
        leaving_top: post-collision ``g*`` of the upward population in row ``ny - 1``, ``[nx]``.
        weight: the D2Q5 weight of the vertical populations.
        alpha_lu: thermal diffusivity, lattice units.
        height_lu: the cell height ``H`` in node spacings (``ny``).

    Returns:
        ``hot_flux``, ``cold_flux``: the heat flux through the bottom and the top wall over
        the conductive flux ``alpha dT / H`` (``dT = 1``).
    """
    conductive = alpha_lu / height_lu
    into_bottom = 2.0 * weight * T_HOT - 2.0 * leaving_bottom
    out_of_top = 2.0 * leaving_top - 2.0 * weight * T_COLD
    return {
        "hot_flux": float(into_bottom.double().mean()) / conductive,
        "cold_flux": float(out_of_top.double().mean()) / conductive,
    }


def kinetic_energy(ux_ff: Tensor, uy_ff: Tensor) -> float:
    """Mean kinetic energy per unit mass ``<|u|^2> / 2``, free-fall units."""
    return float(0.5 * (ux_ff.square() + uy_ff.square()).mean())


def reynolds(ux_ff: Tensor, uy_ff: Tensor, ra: float, pr: float) -> float:
    """``Re = U_rms H / nu = sqrt(<|u|^2>) sqrt(Ra / Pr)``."""
    return math.sqrt(2.0 * kinetic_energy(ux_ff, uy_ff)) * math.sqrt(ra / pr)


def snapshot_figure(temp: Tensor, velocity_ff: Tensor, time_ff: float, title: str = ""):
    """Temperature contour with velocity vectors (the background of the paper's Fig. 9).

    Args:
        temp: ``[ny, nx]``; velocity_ff: ``[2, ny, nx]``; time_ff: the snapshot's time.

    Returns:
        a matplotlib Figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    temp = temp.detach().float().cpu().numpy()
    ux, uy = velocity_ff.detach().float().cpu().numpy()
    ny, nx = temp.shape
    x = (torch.arange(nx).double().numpy() + 0.5) / ny
    y = (torch.arange(ny).double().numpy() + 0.5) / ny
    figure, axes = plt.subplots(figsize=(2 + 5 * nx / ny, 5), constrained_layout=True)
    contour = axes.contourf(x, y, temp, levels=41, cmap="RdBu_r", vmin=-0.5, vmax=0.5)
    stride = max(1, ny // 24)
    axes.quiver(
        x[stride // 2 :: stride],
        y[stride // 2 :: stride],
        ux[stride // 2 :: stride, stride // 2 :: stride],
        uy[stride // 2 :: stride, stride // 2 :: stride],
        color="k",
        width=0.002,
    )
    axes.set(xlabel="x / H", ylabel="y / H", aspect="equal", xlim=(0, nx / ny), ylim=(0, 1))
    axes.set_title(f"{title}  t = {time_ff:.1f}".strip())
    figure.colorbar(contour, ax=axes, label="T", shrink=0.8)
    return figure
