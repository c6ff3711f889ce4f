"""The fused step against the reference step, eager and compiled."""

from __future__ import annotations

import pytest
import torch

from migration.flows.lbm import (
    LatticeUnits,
)
from migration.flows.lbm.layout import PaddedLayout
from migration.flows.lbm.stencils import D2Q5, D2Q9
from migration.flows.lbm.step import (
    StepParameters,
    fused_stepper,
    lbm_step,
)


def _moving_state(shape, dtype, seed=2):
    """9 + 5 populations ``[ny, nx]`` with every population moving."""
    gen = torch.Generator().manual_seed(seed)
    f = [1e-2 * torch.randn(*shape, generator=gen, dtype=dtype) for _ in range(9)]
    g = [0.1 * torch.randn(*shape, generator=gen, dtype=dtype) for _ in range(5)]
    return f, g


def _run_fused(compiled, f, g, params, layout, steps):
    """``steps`` fused steps from ``[ny, nx]`` planes; returns the state ``[14, size]``."""
    dtype = f[0].dtype
    step = fused_stepper(layout, dtype, torch.device("cpu"), compiled=compiled)
    current, spare = step.new_state(dtype, "cpu"), step.new_state(dtype, "cpu")
    for plane, values in zip(current, f + g, strict=True):
        layout.cell(plane).copy_(values)
    for _ in range(steps):
        step(current, spare, params)
        current, spare = spare, current
    return current


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
def test_fused_step_is_the_reference_step(dtype):
    shape = (9, 14)  # walls on every side within reach of every node
    units = LatticeUnits(ra=1e6, pr=0.71, resolution=shape[0], mach=0.2)
    params = StepParameters.from_units(units).as_tensor(dtype, "cpu")
    layout = PaddedLayout(*shape, itemsize=torch.empty((), dtype=dtype).element_size())
    f, g = _moving_state(shape, dtype)
    fused = _run_fused(False, f, g, params, layout, steps=15)
    for _ in range(15):
        f, g = lbm_step(f, g, params)
    for plane, reference in zip(fused, f + g, strict=True):
        torch.testing.assert_close(layout.cell(plane), reference, atol=0, rtol=0)
        assert not plane[: layout.lead].any()  # the lead is never written


def test_compiled_step_matches_eager():
    shape = (48, 48)
    units = LatticeUnits(ra=1e5, pr=0.71, resolution=48, mach=0.1)
    params = StepParameters.from_units(units).as_tensor(torch.float32, "cpu")
    layout = PaddedLayout(*shape)
    f, g = _moving_state(shape, torch.float32)
    eager = _run_fused(False, f, g, params, layout, steps=10)
    compiled = _run_fused(True, f, g, params, layout, steps=10)
    for a, b in zip(compiled, eager, strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


def _mirrored(f, g):
    """The state mirrored up-down (``y -> H - y``, ``c_y -> -c_y``) with ``T -> -T``: the
    Boussinesq cell's own symmetry, hot bottom and cold top exchanged twice."""
    flow_image = [D2Q9.velocities.index((cx, -cy)) for cx, cy in D2Q9.velocities]
    heat_image = [D2Q5.velocities.index((cx, -cy)) for cx, cy in D2Q5.velocities]
    return (
        [f[flow_image[i]].flip(0) for i in range(D2Q9.q)],
        [-g[heat_image[i]].flip(0) for i in range(D2Q5.q)],
    )


def test_the_step_keeps_the_up_down_symmetry_of_the_cell():
    """A state and its mirror image stay each other's image: the walls, the forcing and the
    collisions treat the hot bottom and the cold top alike (to round-off)."""
    shape = (10, 12)
    units = LatticeUnits(ra=1e6, pr=0.71, resolution=shape[0], mach=0.2)
    params = StepParameters.from_units(units).as_tensor(torch.float64, "cpu")
    f, g = _moving_state(shape, torch.float64, seed=5)
    f_image, g_image = _mirrored(f, g)
    for _ in range(40):
        f, g = lbm_step(f, g, params)
        f_image, g_image = lbm_step(f_image, g_image, params)
    f_back, g_back = _mirrored(f_image, g_image)
    for a, b in zip([*f, *g], [*f_back, *g_back], strict=True):
        torch.testing.assert_close(a, b, atol=1e-13, rtol=0)
