"""Lattice stencils: D2Q9 for the flow, D2Q5 for the temperature, with their MRT moment bases.

Populations are numbered rest first, then the axis directions counter-clockwise from +x,
then (D2Q9 only) the diagonals counter-clockwise from (+1, +1):

    D2Q9: 0 (0,0)  1 (1,0)  2 (0,1)  3 (-1,0)  4 (0,-1)  5 (1,1)  6 (-1,1)  7 (-1,-1)  8 (1,-1)
    D2Q5: 0 (0,0)  1 (1,0)  2 (0,1)  3 (-1,0)  4 (0,-1)

Everything here is plain Python numbers: the kernels unroll over populations at trace time,
so no stencil tensor ever enters the hot loop.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Stencil:
    """A velocity set with an orthogonal moment basis ``M`` (rows are moments).

    Attributes:
        name: e.g. ``"D2Q9"``.
        velocities: ``q`` lattice velocities ``(cx, cy)``, lattice units.
        weights: ``q`` equilibrium weights.
        cs2: squared lattice sound speed (D2Q9) or the diffusive ``c_s^2`` (D2Q5).
        moments: the MRT basis, ``q`` rows of ``q`` integers; rows are mutually orthogonal.
        moment_names: one name per row of ``moments``.
    """

    name: str
    velocities: tuple[tuple[int, int], ...]
    weights: tuple[float, ...]
    cs2: float
    moments: tuple[tuple[int, ...], ...]
    moment_names: tuple[str, ...]

    @property
    def q(self) -> int:
        return len(self.velocities)

    @property
    def opposite(self) -> tuple[int, ...]:
        """``opposite[i]`` is the population with velocity ``-c_i``."""
        index = {c: i for i, c in enumerate(self.velocities)}
        return tuple(index[(-cx, -cy)] for cx, cy in self.velocities)

    @property
    def moment_norms(self) -> tuple[int, ...]:
        """``D_k = sum_i M[k, i]^2``, so that ``M^-1 = M^T diag(1 / D)``."""
        return tuple(sum(m * m for m in row) for row in self.moments)


# Lallemand & Luo, Phys. Rev. E 61, 6546 (2000): rho, e, eps, jx, qx, jy, qy, pxx, pxy.
D2Q9 = Stencil(
    name="D2Q9",
    velocities=((0, 0), (1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1)),
    weights=(4 / 9, 1 / 9, 1 / 9, 1 / 9, 1 / 9, 1 / 36, 1 / 36, 1 / 36, 1 / 36),
    cs2=1 / 3,
    moments=(
        (1, 1, 1, 1, 1, 1, 1, 1, 1),
        (-4, -1, -1, -1, -1, 2, 2, 2, 2),
        (4, -2, -2, -2, -2, 1, 1, 1, 1),
        (0, 1, 0, -1, 0, 1, -1, -1, 1),
        (0, -2, 0, 2, 0, 1, -1, -1, 1),
        (0, 0, 1, 0, -1, 1, 1, -1, -1),
        (0, 0, -2, 0, 2, 1, 1, -1, -1),
        (0, 1, -1, 1, -1, 0, 0, 0, 0),
        (0, 0, 0, 0, 0, 1, -1, 1, -1),
    ),
    moment_names=("rho", "e", "eps", "jx", "qx", "jy", "qy", "pxx", "pxy"),
)

# The D2Q5 basis of e.g. Wang, Shu, Huang & Yang, Int. J. Heat Mass Transfer 62 (2013):
# T, heat fluxes jx, jy, and two non-conserved moments.
D2Q5 = Stencil(
    name="D2Q5",
    velocities=((0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)),
    weights=(1 / 3, 1 / 6, 1 / 6, 1 / 6, 1 / 6),
    cs2=1 / 3,
    moments=(
        (1, 1, 1, 1, 1),
        (0, 1, 0, -1, 0),
        (0, 0, 1, 0, -1),
        (-4, 1, 1, 1, 1),
        (0, 1, -1, 1, -1),
    ),
    moment_names=("T", "jx", "jy", "e", "pxx"),
)

# Bytes one node update moves for D2Q9 + D2Q5 in a pull scheme: every population read once
# and written once.
POPULATIONS_PER_NODE = D2Q9.q + D2Q5.q
