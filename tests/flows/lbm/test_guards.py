"""Guards: unstable runs, NaNs and too coarse resolutions are stopped by name."""

from __future__ import annotations

import warnings

import pytest

from migration.flows.lbm import (
    ConfigError,
    RayleighBenardConfig,
    RayleighBenardSolver,
    SimulationDiverged,
)
from migration.flows.lbm.guards import check_resolution
from tests.flows.lbm.helpers import small


def test_guard_stops_an_unstable_run_naming_its_parameters():
    cfg = small(ra=1e9, resolution=16, mach=0.3, allow_coarse=True, check_every=20)
    with pytest.warns(UserWarning, match="too coarse"):
        solver = RayleighBenardSolver(cfg)
    with pytest.raises(SimulationDiverged) as error:
        solver.advance_to(20.0)
    message = str(error.value)
    assert "Ra=1e+09" in message and "resolution=16" in message and "mach=0.3" in message


def test_guard_catches_nan():
    solver = RayleighBenardSolver(small(check_every=5))
    solver.f_post[3][4, 4] = float("nan")
    with pytest.raises(SimulationDiverged, match="diverged"):
        solver.step(5)


def test_too_coarse_resolution_is_refused():
    with pytest.raises(ConfigError, match=r"flow.resolution=64 .* use flow.resolution>=158 "):
        RayleighBenardSolver(RayleighBenardConfig(ra=1e8, resolution=64))


# At Ra = 1e8, Nu ~ 0.138 Ra^0.285 = 26.3: three nodes across the thermal boundary layer
# H / (2 Nu) need 6 Nu = 157.7, so 158 nodes across H.
FINEST_REFUSED_AT_RA_1E8 = 157


def test_the_coarsest_resolution_allowed_resolves_the_boundary_layer():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # neither refused nor warned about
        check_resolution(RayleighBenardConfig(ra=1e8, resolution=FINEST_REFUSED_AT_RA_1E8 + 1))
    coarse = RayleighBenardConfig(ra=1e8, resolution=FINEST_REFUSED_AT_RA_1E8)
    with pytest.raises(ConfigError, match=r"^flow.resolution=157 .* use flow.resolution>=158 "):
        check_resolution(coarse)
    coarse.allow_coarse = True
    with pytest.warns(UserWarning, match=r"^flow.resolution=157 is too coarse"):
        check_resolution(coarse)
