"""Rayleigh-Benard convection by a lattice Boltzmann method (D2Q9 + D2Q5 MRT) in torch."""

from migration.flows.lbm.guards import SimulationDiverged
from migration.flows.lbm.rb_schema import ConfigError, RayleighBenardConfig, validate
from migration.flows.lbm.solver import RayleighBenardSolver
from migration.flows.lbm.units import LatticeUnits

__all__ = [
    "ConfigError",
    "LatticeUnits",
    "RayleighBenardConfig",
    "RayleighBenardSolver",
    "SimulationDiverged",
    "validate",
]
