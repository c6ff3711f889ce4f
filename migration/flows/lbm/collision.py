"""Multi-relaxation-time collisions, written one expression per population.

Every function takes and returns *planes*: sequences of ``[ny, nx]`` tensors, one per
population, so that under ``torch.compile`` the whole collision becomes a single fused loop
over nodes (no stacking, no gathers). All quantities are in lattice units.

The flow populations are stored *shifted* by their rest weights, ``f~_i = f_i - w_i``
(the fluid at rest with density 1 is all zeros), which keeps float32 round-off at the
level of the velocity fluctuations rather than of the density.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor

from migration.flows.lbm.stencils import D2Q5, D2Q9, Stencil

Planes = Sequence[Tensor]


def to_moments(planes: Planes, stencil: Stencil) -> list[Tensor]:
    """``m_k = sum_i M[k, i] f_i``; ``planes`` and the result are ``q`` tensors ``[ny, nx]``."""
    return [_combine(planes, row) for row in stencil.moments]


def from_moments(moments: Planes, stencil: Stencil) -> list[Tensor]:
    """``f_i = sum_k M[k, i] m_k / D_k`` (``M^-1 = M^T diag(1/D)``, ``M`` orthogonal)."""
    norms = stencil.moment_norms
    columns = zip(*stencil.moments, strict=True)
    return [
        _combine(moments, [m / d for m, d in zip(column, norms, strict=True)]) for column in columns
    ]


def _combine(planes: Planes, coefficients: Sequence[float]) -> Tensor:
    """``sum_i c_i planes_i``, skipping zero coefficients and multiplying only where needed."""
    total = None
    for plane, c in zip(planes, coefficients, strict=True):
        if c == 0:
            continue
        term = plane if abs(c) == 1 else plane * abs(c)
        if total is None:
            total = term if c > 0 else -term
        else:
            total = total + term if c > 0 else total - term
    assert total is not None
    return total


def collide_flow(
    f: Planes,
    force_y: Tensor,
    s_e: Tensor | float,
    s_eps: Tensor | float,
    s_q: Tensor | float,
    s_nu: Tensor | float,
) -> tuple[list[Tensor], Tensor, Tensor, Tensor]:
    """D2Q9 MRT collision with Guo forcing in moment space.

    ``m* = m - S (m - m_eq) + (I - S/2) F_m`` (Lallemand & Luo 2000; Guo, Zheng & Shi,
    Phys. Rev. E 65, 046308 (2002) for the forcing), with the force along ``+y`` only.

    Args:
        f: 9 pre-collision populations ``f_i - w_i``, each ``[ny, nx]``.
        force_y: body force per unit volume along ``+y`` at each node, ``[ny, nx]``.
        s_e, s_eps: relaxation rates of the energy moments (bulk viscosity).
        s_q: relaxation rate of the energy fluxes ``qx, qy``.
        s_nu: relaxation rate of the stresses, ``nu = (1/s_nu - 1/2) / 3``.

    Returns:
        (9 post-collision populations ``f*_i - w_i``, density ``rho``, velocity ``ux, uy``),
        the macroscopic fields ``[ny, nx]`` of the pre-collision state, with the half-force
        shift ``u = (j + F dt/2) / rho``.
    """
    drho, e, eps, jx, qx, jy, qy, pxx, pxy = to_moments(f, D2Q9)
    rho = 1.0 + drho
    ux = jx / rho
    uy = (jy + 0.5 * force_y) / rho
    usq_rho = rho * (ux * ux + uy * uy)
    fy_uy = force_y * uy  # u . F
    # Relax towards equilibrium; the equilibria of e and eps are shifted by the moments of w.
    e_post = e - s_e * (e - (3.0 * usq_rho - 2.0 * drho)) + (1.0 - 0.5 * s_e) * (6.0 * fy_uy)
    eps_post = eps - s_eps * (eps - (drho - 3.0 * usq_rho)) - (1.0 - 0.5 * s_eps) * (6.0 * fy_uy)
    jy_post = jy + force_y  # conserved up to the force: j* = j + F
    qx_post = qx - s_q * (qx + rho * ux)
    qy_post = qy - s_q * (qy + rho * uy) - (1.0 - 0.5 * s_q) * force_y
    pxx_post = pxx - s_nu * (pxx - rho * (ux * ux - uy * uy)) - (1.0 - 0.5 * s_nu) * (2.0 * fy_uy)
    pxy_post = pxy - s_nu * (pxy - rho * ux * uy) + (1.0 - 0.5 * s_nu) * (force_y * ux)
    post = from_moments(
        (drho, e_post, eps_post, jx, qx_post, jy_post, qy_post, pxx_post, pxy_post), D2Q9
    )
    return post, rho, ux, uy


def collide_temperature(
    g: Planes,
    ux: Tensor,
    uy: Tensor,
    s_alpha: Tensor | float,
    s_ghost: Tensor | float,
) -> tuple[list[Tensor], Tensor]:
    """D2Q5 MRT collision for the advection-diffusion of the temperature.

    Equilibrium ``g_eq_i = w_i T (1 + 3 c_i . u)``, i.e. moments ``(T, ux T, uy T, -2T/3, 0)``;
    ``alpha = (1/s_alpha - 1/2) / 3``.

    Args:
        g: 5 pre-collision populations, each ``[ny, nx]``.
        ux, uy: fluid velocity ``[ny, nx]``, lattice units.
        s_alpha: relaxation rate of the heat fluxes.
        s_ghost: relaxation rate of the two non-conserved moments.

    Returns:
        (5 post-collision populations, temperature ``T`` ``[ny, nx]``).
    """
    temp, jx, jy, e, pxx = to_moments(g, D2Q5)
    jx_post = jx - s_alpha * (jx - ux * temp)
    jy_post = jy - s_alpha * (jy - uy * temp)
    e_post = e - s_ghost * (e + (2.0 / 3.0) * temp)
    pxx_post = pxx - s_ghost * pxx
    return from_moments((temp, jx_post, jy_post, e_post, pxx_post), D2Q5), temp


def magic_rate(s_odd: float, magic: float) -> float:
    """The rate ``s`` with ``(1/s_odd - 1/2)(1/s - 1/2) = magic`` (the TRT "magic" number)."""
    return 1.0 / (0.5 + magic / (1.0 / s_odd - 0.5))
