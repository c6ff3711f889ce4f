"""Conversion between lattice units (``_lu``) and free-fall units (``_ff``).

Free-fall units: length ``H`` (cell height), velocity ``U = sqrt(g beta dT H)``, time
``H / U``, temperature ``(T - T0) / dT`` with ``T0`` the mean of the wall temperatures, so
the hot bottom wall is at ``+0.5`` and the cold top wall at ``-0.5``.

Lattice units: node spacing 1, time step 1. ``resolution`` nodes span ``H``, and the
free-fall velocity is ``mach`` times the lattice sound speed ``c_s = 1/sqrt(3)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CS_LU = 1 / math.sqrt(3)  # lattice sound speed of D2Q9, lattice units


@dataclass(frozen=True)
class LatticeUnits:
    """The one unit-conversion object of the solver.

    Args:
        ra: Rayleigh number ``g beta dT H^3 / (nu alpha)``.
        pr: Prandtl number ``nu / alpha``.
        resolution: lattice nodes across the height ``H``.
        mach: free-fall velocity over the lattice sound speed.
    """

    ra: float
    pr: float
    resolution: int
    mach: float

    @property
    def velocity_ff_lu(self) -> float:
        """One free-fall velocity, in lattice units (node spacings per step)."""
        return self.mach * CS_LU

    @property
    def length_ff_lu(self) -> float:
        """One free-fall length ``H``, in lattice units (node spacings)."""
        return float(self.resolution)

    @property
    def time_ff_lu(self) -> float:
        """One free-fall time ``H / U``, in lattice steps."""
        return self.length_ff_lu / self.velocity_ff_lu

    @property
    def nu_lu(self) -> float:
        """Kinematic viscosity, lattice units: ``nu_ff = sqrt(Pr / Ra)``."""
        return math.sqrt(self.pr / self.ra) * self.velocity_ff_lu * self.length_ff_lu

    @property
    def alpha_lu(self) -> float:
        """Thermal diffusivity, lattice units: ``alpha_ff = 1 / sqrt(Ra Pr)``."""
        return self.velocity_ff_lu * self.length_ff_lu / math.sqrt(self.ra * self.pr)

    @property
    def buoyancy_lu(self) -> float:
        """``g beta`` per unit of free-fall temperature, lattice units: ``U^2 / H``."""
        return self.velocity_ff_lu**2 / self.length_ff_lu

    @property
    def tau_nu(self) -> float:
        """D2Q9 shear relaxation time: ``nu = c_s^2 (tau - 1/2)``."""
        return 3 * self.nu_lu + 0.5

    @property
    def tau_alpha(self) -> float:
        """D2Q5 flux relaxation time: ``alpha = c_s^2 (tau - 1/2)``, ``c_s^2 = 1/3``."""
        return 3 * self.alpha_lu + 0.5

    def velocity_to_ff(self, velocity_lu: float) -> float:
        return velocity_lu / self.velocity_ff_lu

    def steps_to_ff(self, steps: float) -> float:
        """Lattice steps -> free-fall time."""
        return steps / self.time_ff_lu

    def time_to_steps(self, time_ff: float) -> int:
        """Free-fall time -> whole lattice steps (rounded)."""
        return round(time_ff * self.time_ff_lu)

    def as_dict(self) -> dict[str, float]:
        """The lattice parameters a run used, for ``observables.json``."""
        return {
            "resolution": self.resolution,
            "mach": self.mach,
            "velocity_ff_lu": self.velocity_ff_lu,
            "time_ff_lu": self.time_ff_lu,
            "nu_lu": self.nu_lu,
            "alpha_lu": self.alpha_lu,
            "buoyancy_lu": self.buoyancy_lu,
            "tau_nu": self.tau_nu,
            "tau_alpha": self.tau_alpha,
        }
