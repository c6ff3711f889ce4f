"""The haloed flat planes: a pull reads the upstream node."""

from __future__ import annotations

import pytest
import torch

from migration.flows.lbm.halo import fill_halos
from migration.flows.lbm.layout import PaddedLayout
from migration.flows.lbm.stencils import D2Q5, D2Q9
from migration.flows.lbm.step import fused_stepper, stream_flow, stream_temperature


@pytest.mark.parametrize("shape", [(7, 11), (12, 5)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_layout_pull_reads_the_upstream_node(shape):
    ny, nx = shape
    layout = PaddedLayout(ny, nx, itemsize=8)
    plane = layout.new_plane(torch.float64, "cpu")
    values = torch.arange(ny * nx, dtype=torch.float64).view(ny, nx) + 1
    layout.cell(plane).copy_(values)
    assert layout.start * 8 % 64 == 0  # aligned stores
    col = (torch.arange(layout.span) + layout.stride + 1) % layout.stride - 1
    inside = (col >= 0) & (col < nx)  # the span less its halo columns
    assert int(inside.sum()) == ny * nx
    for cx, cy in D2Q9.velocities:
        pulled = layout.pull(plane, cx, cy)[inside].view(ny, nx)
        # out[y, x] = values[y - cy, x - cx], zero (the halo) where that lies outside
        expected = torch.zeros(ny + 2, nx + 2, dtype=torch.float64)
        expected[1:-1, 1:-1] = values
        expected = expected[1 - cy : 1 - cy + ny, 1 - cx : 1 - cx + nx]
        torch.testing.assert_close(pulled, expected, atol=0, rtol=0)


@pytest.mark.parametrize("shape", [(6, 9), (10, 4)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_filled_halos_pull_the_walls_of_the_reference_streaming(shape):
    """After :func:`fill_halos`, a plain pull of every population is the reference streaming
    with its walls: bounce-back, anti-bounce-back at the bottom and top, adiabatic sides."""
    ny, nx = shape
    layout = PaddedLayout(ny, nx, itemsize=8)
    gen = torch.Generator().manual_seed(3)
    state = [torch.randn(ny, nx, generator=gen, dtype=torch.float64) for _ in range(14)]
    step = fused_stepper(layout, torch.float64, torch.device("cpu"), compiled=False)
    planes = step.new_state(torch.float64, "cpu")
    for plane, values in zip(planes, state, strict=True):
        layout.cell(plane).copy_(values)
    t_hot, t_cold = torch.tensor(0.5, dtype=torch.float64), torch.tensor(-0.5, dtype=torch.float64)
    fill_halos(planes, step.links, t_hot, t_cold)
    expected = stream_flow(state[:9]) + stream_temperature(state[9:], t_hot, t_cold)
    velocities = D2Q9.velocities + D2Q5.velocities
    assert len(velocities) == len(planes)
    col = (torch.arange(layout.span) + layout.stride + 1) % layout.stride - 1
    inside = (col >= 0) & (col < nx)
    for plane, (cx, cy), reference in zip(planes, velocities, expected, strict=True):
        pulled = layout.pull(plane, cx, cy)[inside].view(ny, nx)
        torch.testing.assert_close(pulled, reference, atol=0, rtol=0)
    assert not any(plane[: layout.lead].any() for plane in planes)
