"""The double gyre against its formula (Shadden et al. 2005; reference/README.md)."""

import math

import pytest
import torch

from migration.flows import DoubleGyre

# The CPU is the reference; another device is compared with it only where torch has one.
DEVICES = [
    pytest.param(
        "cuda",
        marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no second device here"),
    )
]


def formula(x, y, t, A, eps, omega):
    """u = -dpsi/dy, v = dpsi/dx of psi = A sin(pi f) sin(pi y), written out by hand."""
    a = eps * math.sin(omega * t)
    b = 1 - 2 * eps * math.sin(omega * t)
    f = a * x * x + b * x
    u = -math.pi * A * math.sin(math.pi * f) * math.cos(math.pi * y)
    v = math.pi * A * math.cos(math.pi * f) * math.sin(math.pi * y) * (2 * a * x + b)
    return u, v


@pytest.mark.parametrize(
    "params", [(0.1, 0.25, 2 * math.pi / 10), (0.5, 1.0, 1.3), (0.01, 0.0, 0.0)]
)
def test_velocity_matches_formula_at_random_points(params):
    A, eps, omega = params
    gen = torch.Generator().manual_seed(1)
    pos = torch.rand(200, 2, generator=gen, dtype=torch.float64) * torch.tensor([2.0, 1.0])
    t = torch.rand(200, generator=gen, dtype=torch.float64) * 30
    vel = DoubleGyre(A, eps, omega).velocity(pos, t)
    expected = torch.tensor(
        [formula(*p.tolist(), float(s), A, eps, omega) for p, s in zip(pos, t, strict=True)],
        dtype=torch.float64,
    )
    torch.testing.assert_close(vel, expected, rtol=1e-12, atol=1e-14)


def test_divergence_free_by_autograd():
    flow = DoubleGyre(A=0.3, eps=0.7, omega=1.1)
    pos = (torch.rand(500, 2, dtype=torch.float64) * torch.tensor([2.0, 1.0])).requires_grad_()
    t = torch.rand(500, dtype=torch.float64) * 10
    vel = flow.velocity(pos, t)
    du_dx = torch.autograd.grad(vel[:, 0].sum(), pos, retain_graph=True)[0][:, 0]
    dv_dy = torch.autograd.grad(vel[:, 1].sum(), pos)[0][:, 1]
    assert (du_dx + dv_dy).abs().max() < 1e-12
    assert du_dx.abs().max() > 0.1  # the flow is not trivially zero


def test_no_normal_velocity_on_the_boundary():
    flow = DoubleGyre(eps=0.25)
    s = torch.linspace(0, 1, 50, dtype=torch.float64)
    t = torch.linspace(0, 10, 50, dtype=torch.float64)
    walls = {
        "bottom": (torch.stack([2 * s, 0 * s], -1), 1),
        "top": (torch.stack([2 * s, 0 * s + 1], -1), 1),
        "left": (torch.stack([0 * s, s], -1), 0),
        "right": (torch.stack([0 * s + 2, s], -1), 0),
    }
    for name, (pos, normal) in walls.items():
        assert flow.velocity(pos, t)[:, normal].abs().max() < 1e-12, name


def test_gyres_turn_as_the_paper_describes():
    """Leftward along the top of the right gyre, downward at x = 1, upward near x = 0."""
    flow = DoubleGyre(eps=0.0)
    pos = torch.tensor([[1.5, 0.95], [1.0, 0.5], [0.05, 0.5]])
    u = flow.velocity(pos, torch.zeros(3))
    assert u[0, 0] < 0 and u[1, 1] < 0 and u[2, 1] > 0


def test_max_speed_bounds_the_field():
    flow = DoubleGyre(A=0.1, eps=0.25)
    pos = torch.rand(20000, 2) * torch.tensor([2.0, 1.0])
    t = torch.rand(20000) * 10
    assert flow.velocity(pos, t).norm(dim=-1).max() <= flow.max_speed


@pytest.mark.parametrize("device", DEVICES)
def test_same_on_every_device(device):
    pos = torch.rand(64, 2) * torch.tensor([2.0, 1.0])
    t = torch.rand(64) * 10
    cpu = DoubleGyre().velocity(pos, t)
    other = DoubleGyre().to(device).velocity(pos.to(device), t.to(device)).cpu()
    torch.testing.assert_close(other, cpu, rtol=1e-5, atol=1e-6)
