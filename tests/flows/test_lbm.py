"""Physics of the Rayleigh-Benard lattice Boltzmann solver (migration.flows.lbm)."""

from __future__ import annotations

import math
import statistics
import warnings

import pytest
import torch

from migration.flows.lbm import (
    ConfigError,
    LatticeUnits,
    RayleighBenardConfig,
    RayleighBenardSolver,
    SimulationDiverged,
)
from migration.flows.lbm.collision import collide_flow, collide_temperature
from migration.flows.lbm.guards import check_resolution
from migration.flows.lbm.layout import PaddedLayout
from migration.flows.lbm.stencils import D2Q5, D2Q9
from migration.flows.lbm.step import (
    StepParameters,
    compiled_fused_step,
    fused_step,
    lbm_step,
)

DTYPES = [pytest.param("float32", id="float32"), pytest.param("float64", id="float64")]


def small(**overrides) -> RayleighBenardConfig:
    """A cheap square cell, eager, for the invariants."""
    base = dict(ra=1e4, aspect_ratio=1.0, resolution=16, mach=0.2, compile=False, duration=1.0)
    base.update(overrides)
    base.setdefault("average_from", 0.0)
    return RayleighBenardConfig(**base)


@pytest.mark.parametrize("stencil", [D2Q9, D2Q5], ids=lambda s: s.name)
def test_moment_basis_is_orthogonal_and_matches_weights(stencil):
    rows = stencil.moments
    for a in range(stencil.q):
        for b in range(a + 1, stencil.q):
            assert sum(x * y for x, y in zip(rows[a], rows[b], strict=True)) == 0
    assert math.isclose(sum(stencil.weights), 1.0)
    cs2 = sum(w * cx * cx for w, (cx, _) in zip(stencil.weights, stencil.velocities, strict=True))
    assert math.isclose(cs2, stencil.cs2)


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


def test_units_give_the_free_fall_transport_coefficients():
    units = LatticeUnits(ra=1e6, pr=0.71, resolution=64, mach=0.1)
    length, speed = units.length_ff_lu, units.velocity_ff_lu
    assert math.isclose(units.nu_lu / (length * speed), math.sqrt(0.71 / 1e6))
    assert math.isclose(units.alpha_lu / (length * speed), 1 / math.sqrt(0.71e6))
    # Ra = g beta dT H^3 / (nu alpha), all in lattice units with dT = 1
    assert math.isclose(units.buoyancy_lu * length**3 / (units.nu_lu * units.alpha_lu), 1e6)
    assert math.isclose(units.steps_to_ff(units.time_ff_lu), 1.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_mass_is_conserved_to_round_off(dtype):
    solver = RayleighBenardSolver(small(dtype=dtype, perturbation=0.2))
    mass = solver.mass_lu()
    solver.step(1500)
    assert solver.reynolds() > 1.0  # the flow is really moving
    drift = abs(solver.mass_lu() - mass) / mass
    assert drift < (1e-6 if dtype == "float32" else 1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
def test_conductive_state_below_onset_stays_at_rest(dtype):
    solver = RayleighBenardSolver(small(ra=1e3, mach=0.3, dtype=dtype, perturbation=0.05))
    solver.advance_to(25.0)  # perturbations decay at Ra = 1000 < 1708
    speed = solver.velocity_ff().square().sum(0).sqrt().max()
    assert speed < 5e-4  # a residual ~2e-4 of the free-fall velocity; convection gives ~0.1
    ny = solver.shape[0]
    linear = 0.5 - (torch.arange(ny, dtype=torch.float64) + 0.5) / ny  # T = 1/2 - y
    torch.testing.assert_close(solver.temperature().double().mean(1), linear, atol=1e-4, rtol=0)
    nu = solver.nusselt()
    for name in ("hot", "cold", "volume"):
        assert nu[name] == pytest.approx(1.0, abs=2e-3)
    for name in ("hot_flux", "cold_flux"):  # the link exchange: within 0.5% of alpha dT/H
        assert nu[name] == pytest.approx(1.0, abs=5e-3)
    assert abs(solver.temperature_mean()) < 1e-4


def _moving_state(shape, dtype, seed=2):
    """9 + 5 populations ``[ny, nx]`` with every population moving."""
    gen = torch.Generator().manual_seed(seed)
    f = [1e-2 * torch.randn(*shape, generator=gen, dtype=dtype) for _ in range(9)]
    g = [0.1 * torch.randn(*shape, generator=gen, dtype=dtype) for _ in range(5)]
    return f, g


def _run_fused(step, f, g, params, layout, steps):
    """``steps`` fused steps from ``[ny, nx]`` planes; returns the ``[ny, nx]`` cell views."""
    dtype = f[0].dtype
    current = [layout.new_plane(dtype, "cpu") for _ in range(14)]
    spare = [layout.new_plane(dtype, "cpu") for _ in range(14)]
    for plane, values in zip(current, f + g, strict=True):
        layout.cell(plane).copy_(values)
    masks = layout.side_masks("cpu")
    for _ in range(steps):
        step(current[:9], current[9:], spare[:9], spare[9:], params, masks, layout)
        current, spare = spare, current
    return current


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


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
def test_fused_step_is_the_reference_step(dtype):
    shape = (9, 14)  # walls on every side within reach of every node
    units = LatticeUnits(ra=1e6, pr=0.71, resolution=shape[0], mach=0.2)
    params = StepParameters.from_units(units).as_tensor(dtype, "cpu")
    layout = PaddedLayout(*shape, itemsize=torch.empty((), dtype=dtype).element_size())
    f, g = _moving_state(shape, dtype)
    fused = _run_fused(fused_step, f, g, params, layout, steps=15)
    for _ in range(15):
        f, g = lbm_step(f, g, params)
    for plane, reference in zip(fused, f + g, strict=True):
        torch.testing.assert_close(layout.cell(plane), reference, atol=0, rtol=0)
        outside = plane.clone()
        layout.cell(outside).zero_()
        assert not outside.any()  # halo and lead stay zero


def test_compiled_step_matches_eager():
    shape = (48, 48)
    units = LatticeUnits(ra=1e5, pr=0.71, resolution=48, mach=0.1)
    params = StepParameters.from_units(units).as_tensor(torch.float32, "cpu")
    layout = PaddedLayout(*shape)
    f, g = _moving_state(shape, torch.float32)
    eager = _run_fused(fused_step, f, g, params, layout, steps=10)
    step = compiled_fused_step(layout, torch.float32, torch.device("cpu"))
    compiled = _run_fused(step, f, g, params, layout, steps=10)
    for a, b in zip(compiled, eager, strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


def test_nusselt_at_ra_1e5_matches_the_reference():
    """Nu = 3.92 at Ra = 1e5, Pr = 0.71, Gamma = 1: Xu et al., Phys. Fluids 34, 013609 (2022)."""
    cfg = RayleighBenardConfig(ra=1e5, aspect_ratio=1.0, resolution=48, mach=0.1, duration=100)
    solver = RayleighBenardSolver(cfg)
    samples = []
    for t in range(70, 101, 2):  # steady from t ~ 60
        solver.advance_to(float(t))
        samples.append(solver.nusselt())
    names = ("hot", "cold", "volume", "hot_flux", "cold_flux")
    mean = {k: statistics.fmean(s[k] for s in samples) for k in names}
    for value in mean.values():
        assert value == pytest.approx(3.92, rel=0.02)
    assert max(mean.values()) / min(mean.values()) - 1 < 0.02
    # steady: the heat in through the bottom is the heat out through the top
    assert mean["hot_flux"] == pytest.approx(mean["cold_flux"], rel=1e-3)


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


# At Ra = 1e8, Nu ~ 0.138 Ra^0.285 = 26.3: three nodes across the thermal boundary layer
# H / (2 Nu) need 6 Nu = 157.7, so 158 nodes across H.
FINEST_REFUSED_AT_RA_1E8 = 157


def test_too_coarse_resolution_is_refused():
    with pytest.raises(ConfigError, match=r"flow.resolution=64 .* use flow.resolution>=158 "):
        RayleighBenardSolver(RayleighBenardConfig(ra=1e8, resolution=64))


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


@pytest.mark.parametrize(
    ("field", "value"),
    [("ra", -1.0), ("pr", 0.0), ("resolution", 4), ("mach", 0.5), ("dtype", "float16")],
)
def test_out_of_range_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"^flow\.{field}="):
        RayleighBenardSolver(small(**{field: value}))
