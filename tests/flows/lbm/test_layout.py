"""The haloed flat planes: a pull reads the upstream node."""

from __future__ import annotations

import pytest
import torch

from migration.flows.lbm.layout import PaddedLayout
from migration.flows.lbm.stencils import D2Q9


@pytest.mark.parametrize("shape", [(7, 11), (12, 5)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_layout_pull_reads_the_upstream_node(shape):
    ny, nx = shape
    layout = PaddedLayout(ny, nx, itemsize=8)
    plane = layout.new_plane(torch.float64, "cpu")
    values = torch.arange(ny * nx, dtype=torch.float64).view(ny, nx) + 1
    layout.cell(plane).copy_(values)
    assert layout.start * 8 % 64 == 0  # aligned stores
    left, right, halo = layout.side_masks("cpu")
    bottom, top = layout.bottom_top("cpu")
    inside = ~halo
    assert int(inside.sum()) == ny * nx and not layout.here(plane)[halo].any()
    assert int(left.sum()) == int(right.sum()) == ny and not (left & halo).any()
    assert int(bottom.sum()) == int(top.sum()) == nx
    for cx, cy in D2Q9.velocities:
        pulled = layout.pull(plane, cx, cy)[inside].view(ny, nx)
        # out[y, x] = values[y - cy, x - cx], zero (the halo) where that lies outside
        expected = torch.zeros(ny + 2, nx + 2, dtype=torch.float64)
        expected[1:-1, 1:-1] = values
        expected = expected[1 - cy : 1 - cy + ny, 1 - cx : 1 - cx + nx]
        torch.testing.assert_close(pulled, expected, atol=0, rtol=0)
