"""MRT collisions: what they conserve and the force they add."""

from __future__ import annotations

import pytest
import torch

from migration.flows.lbm.collision import collide_flow, collide_temperature
from migration.flows.lbm.stencils import D2Q5, D2Q9


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
def test_flow_collision_conserves_mass_and_adds_the_force(dtype):
    gen = torch.Generator().manual_seed(1)
    f = [1e-2 * torch.randn(4, 5, generator=gen, dtype=dtype) for _ in range(9)]
    force = 1e-3 * torch.randn(4, 5, generator=gen, dtype=dtype)
    post, _, _, _ = collide_flow(f, force, 1.1, 1.0, 1.2, 1.7)
    tol = 1e-6 if dtype == torch.float32 else 1e-14
    torch.testing.assert_close(sum(post), sum(f), atol=tol, rtol=0)
    for axis in (0, 1):
        j_before = sum(c[axis] * fi for c, fi in zip(D2Q9.velocities, f, strict=True))
        j_after = sum(c[axis] * fi for c, fi in zip(D2Q9.velocities, post, strict=True))
        torch.testing.assert_close(j_after, j_before + (force if axis else 0), atol=tol, rtol=0)


def test_temperature_collision_conserves_temperature_and_keeps_equilibrium():
    temp = torch.linspace(-0.5, 0.5, 6).view(2, 3).double()
    ux, uy = 0.01 * torch.ones_like(temp), -0.02 * torch.ones_like(temp)
    g_eq = [
        w * temp * (1 + 3 * (cx * ux + cy * uy))
        for w, (cx, cy) in zip(D2Q5.weights, D2Q5.velocities, strict=True)
    ]
    post, t_out = collide_temperature(g_eq, ux, uy, 1.3, 0.7)
    torch.testing.assert_close(t_out, temp)
    for a, b in zip(post, g_eq, strict=True):  # equilibrium is a fixed point
        torch.testing.assert_close(a, b)
