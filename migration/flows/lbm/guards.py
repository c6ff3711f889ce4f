"""Checks that refuse a hopeless run before it starts, and stop a run that blows up."""

from __future__ import annotations

import math
import warnings

from migration.flows.lbm.rb_schema import (
    MIN_BOUNDARY_LAYER_NODES,
    ConfigError,
    RayleighBenardConfig,
    boundary_layer_nodes,
    estimated_nusselt,
)


class SimulationDiverged(RuntimeError):
    """The lattice state went non-finite or beyond the stable velocity range."""


def check_resolution(cfg: RayleighBenardConfig) -> None:
    """Refuse (or, with ``allow_coarse``, warn about) fewer than 3 nodes across ``H / (2 Nu)``."""
    nodes = boundary_layer_nodes(cfg.ra, cfg.resolution)
    if nodes >= MIN_BOUNDARY_LAYER_NODES:
        return
    nu = estimated_nusselt(cfg.ra)
    needed = math.ceil(MIN_BOUNDARY_LAYER_NODES * 2 * nu)
    message = (
        f"flow.resolution={cfg.resolution} is too coarse for Ra={cfg.ra:g}: the thermal boundary "
        f"layer H/(2 Nu) with Nu ~ {nu:.1f} spans {nodes:.1f} nodes, fewer than "
        f"{MIN_BOUNDARY_LAYER_NODES:g}; use flow.resolution>={needed} "
        "(or flow.allow_coarse=true to run anyway)"
    )
    if not cfg.allow_coarse:
        raise ConfigError(message)
    warnings.warn(message, stacklevel=2)


def check_stability(max_speed_lu: float, step: int, time_ff: float, cfg: RayleighBenardConfig):
    """Raise :class:`SimulationDiverged` if ``max_speed_lu`` is NaN or beyond the limit."""
    if math.isfinite(max_speed_lu) and max_speed_lu <= cfg.max_velocity_lu:
        return
    raise SimulationDiverged(
        f"the lattice Boltzmann run diverged at step {step} (t = {time_ff:.2f} free-fall times): "
        f"max |u| = {max_speed_lu:.3g} lattice units (limit {cfg.max_velocity_lu:g}) with "
        f"Ra={cfg.ra:g}, resolution={cfg.resolution}, mach={cfg.mach:g}; "
        "increase flow.resolution or lower flow.mach"
    )
