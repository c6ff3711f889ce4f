"""The D2Q9 and D2Q5 stencils: moment bases and weights."""

from __future__ import annotations

import math

import pytest

from migration.flows.lbm.stencils import D2Q5, D2Q9


@pytest.mark.parametrize("stencil", [D2Q9, D2Q5], ids=lambda s: s.name)
def test_moment_basis_is_orthogonal_and_matches_weights(stencil):
    rows = stencil.moments
    for a in range(stencil.q):
        for b in range(a + 1, stencil.q):
            assert sum(x * y for x, y in zip(rows[a], rows[b], strict=True)) == 0
    assert math.isclose(sum(stencil.weights), 1.0)
    cs2 = sum(w * cx * cx for w, (cx, _) in zip(stencil.weights, stencil.velocities, strict=True))
    assert math.isclose(cs2, stencil.cs2)
