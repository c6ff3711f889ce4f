"""Shared helpers of the solver tests."""

from __future__ import annotations

import pytest

from migration.flows.lbm import (
    RayleighBenardConfig,
)

DTYPES = [pytest.param("float32", id="float32"), pytest.param("float64", id="float64")]


def small(**overrides) -> RayleighBenardConfig:
    """A cheap square cell, eager, for the invariants."""
    base = dict(ra=1e4, aspect_ratio=1.0, resolution=16, mach=0.2, compile=False, duration=1.0)
    base.update(overrides)
    base.setdefault("average_from", 0.0)
    return RayleighBenardConfig(**base)
