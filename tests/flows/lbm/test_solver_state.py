"""RayleighBenardSolver.state_dict / load_state_dict: a run continues exactly where it stopped."""

from __future__ import annotations

import pytest
import torch

from migration.flows.lbm import RayleighBenardConfig, RayleighBenardSolver


def small(**overrides) -> RayleighBenardConfig:
    base = dict(ra=1e4, aspect_ratio=2.0, resolution=16, mach=0.2, compile=False, duration=1.0)
    return RayleighBenardConfig(**{**base, "average_from": 0.0, **overrides})


def test_a_restored_state_continues_bit_for_bit():
    whole = RayleighBenardSolver(small())
    whole.step(60)
    first = RayleighBenardSolver(small())
    first.step(30)
    resumed = RayleighBenardSolver(small(seed=5))  # another start, overwritten by the state
    resumed.load_state_dict(first.state_dict())
    assert resumed.steps == 30 and resumed.time_ff == first.time_ff
    resumed.step(30)
    assert torch.equal(resumed.velocity_ff(), whole.velocity_ff())
    assert torch.equal(resumed.temperature(), whole.temperature())


def test_a_state_of_another_lattice_is_refused():
    state = RayleighBenardSolver(small(resolution=24)).state_dict()
    with pytest.raises(ValueError, match="does not fit this lattice"):
        RayleighBenardSolver(small()).load_state_dict(state)
