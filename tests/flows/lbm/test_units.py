"""Lattice and free-fall units."""

from __future__ import annotations

import math

from migration.flows.lbm import (
    LatticeUnits,
)


def test_units_give_the_free_fall_transport_coefficients():
    units = LatticeUnits(ra=1e6, pr=0.71, resolution=64, mach=0.1)
    length, speed = units.length_ff_lu, units.velocity_ff_lu
    assert math.isclose(units.nu_lu / (length * speed), math.sqrt(0.71 / 1e6))
    assert math.isclose(units.alpha_lu / (length * speed), 1 / math.sqrt(0.71e6))
    # Ra = g beta dT H^3 / (nu alpha), all in lattice units with dT = 1
    assert math.isclose(units.buoyancy_lu * length**3 / (units.nu_lu * units.alpha_lu), 1e6)
    assert math.isclose(units.steps_to_ff(units.time_ff_lu), 1.0)
