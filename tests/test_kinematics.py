"""The kinematics over a decision interval: the paper's step kept, the schemes' orders, the
energy integrated along the path, walls crossed within a step, the naive agent's quadrature."""

import math

import pytest
import torch

from migration.agents.naive import naive_trajectories
from migration.envs import LEFT_DOMAIN, MigrationEnv, TaskParams
from migration.envs.kinematics import SCHEMES, integrate, quadrature
from migration.flows import DoubleGyre
from migration.flows.base import Flow


class Rotation(Flow):
    """Solid-body rotation ``u = omega (-(y - 1/2), x - 1)`` about (1, 1/2) on [0, 2] x [0, 1]:
    circles, exact solution known."""

    length, height = 2.0, 1.0
    omega = 1.0

    @property
    def max_speed(self):
        return 1.0

    def velocity(self, pos, t):
        x, y = pos.unbind(-1)
        return self.omega * torch.stack([-(y - 0.5), x - 1.0], -1)


def rotated(pos: torch.Tensor, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    x, y = pos[:, 0] - 1.0, pos[:, 1] - 0.5
    return torch.stack([1.0 + c * x - s * y, 0.5 + s * x + c * y], -1)


def move(flow, pos, t, u_propel, dt, scheme, substeps):
    velocity = lambda x, s: flow.velocity(x, s.squeeze(-1))  # noqa: E731
    return integrate(velocity, flow.inside, pos, t, u_propel, dt, scheme, substeps)


def test_the_default_is_the_papers_explicit_step_to_the_bit():
    flow = DoubleGyre()
    pos = torch.rand(64, 2, generator=torch.Generator().manual_seed(0)) * torch.tensor([2, 1])
    t = torch.rand(64, 1)
    u_propel = 0.1 * torch.rand(64, 2) - 0.05
    new, energy, crossed = move(flow, pos, t, u_propel, 0.1, "euler", 1)
    u_agent = flow.velocity(pos, t.squeeze(-1)) + u_propel
    assert torch.equal(new, pos + 0.1 * u_agent)
    assert torch.equal(energy, 0.1 * 0.5 * u_agent.square().sum(-1, keepdim=True))
    assert not crossed.any()


@pytest.mark.parametrize("scheme, order", [("euler", 1), ("midpoint", 2), ("rk4", 4)])
def test_each_scheme_converges_at_its_order_on_circles(scheme, order):
    flow = Rotation()
    pos = torch.tensor([[1.3, 0.5], [1.0, 0.2], [0.8, 0.6]], dtype=torch.float64)
    t = torch.zeros(3, 1, dtype=torch.float64)
    exact = rotated(pos, 1.0)
    errors = [
        float((move(flow, pos, t, torch.zeros_like(pos), 1.0, scheme, n)[0] - exact).norm())
        for n in (4, 8)
    ]
    assert errors[0] / errors[1] == pytest.approx(2**order, rel=0.2)


def test_kinetic_energy_is_integrated_along_the_path():
    # on a circle of radius r the speed is omega r throughout: E_total = 1/2 (omega r)^2 dt
    flow = Rotation()
    pos = torch.tensor([[1.3, 0.5]], dtype=torch.float64)
    t = torch.zeros(1, 1, dtype=torch.float64)
    _, energy, _ = move(flow, pos, t, torch.zeros_like(pos), 1.0, "rk4", 8)
    assert float(energy) == pytest.approx(0.5 * 0.3**2, rel=2e-5)  # stages leave the circle


def test_a_wall_crossed_within_the_interval_counts_even_if_the_agent_comes_back():
    class Reversing(Flow):  # pushes out through x = 2 until t = 0.5, then back in
        length, height = 2.0, 1.0

        @property
        def max_speed(self):
            return 1.0

        def velocity(self, pos, t):
            u = torch.where(t < 0.5, 1.0, -1.0)
            return torch.stack([u, torch.zeros_like(u)], -1)

    flow = Reversing()
    pos = torch.tensor([[1.9, 0.5], [1.0, 0.5]])
    t = torch.zeros(2, 1)
    new, _, crossed = move(flow, pos, t, torch.zeros_like(pos), 1.0, "euler", 4)
    assert flow.inside(new).all()  # both are back inside at the end of the interval
    assert crossed.tolist() == [True, False]
    env = MigrationEnv(Reversing(), TaskParams(dt=1.0, substeps=4), num_agents=2)
    td = env.reset()
    td["position"] = pos
    td["action"] = torch.zeros(2, 2)
    assert env.step(td)["next", "outcome"][:, 0].tolist() == [LEFT_DOMAIN, 0]


@pytest.mark.parametrize("scheme, error", [("euler", 5e-3), ("midpoint", 5e-5), ("rk4", 1e-9)])
def test_quadrature_is_the_scheme_on_an_integrand_of_time_alone(scheme, error):
    assert scheme in SCHEMES
    t = torch.tensor([[0.0], [0.3]], dtype=torch.float64)
    integral = quadrature(torch.cos, t, 0.5, scheme, 16)
    assert torch.allclose(integral, torch.sin(t + 0.5) - torch.sin(t), atol=error)


def test_the_env_steps_all_agents_with_sub_steps_and_keeps_the_reward_of_the_observed_flow():
    flow = DoubleGyre()
    plain = MigrationEnv(flow, TaskParams(), num_agents=16, seed=3)
    fine = MigrationEnv(flow, TaskParams(integrator="rk4", substeps=4), num_agents=16, seed=3)
    td_plain, td_fine = plain.reset(), fine.reset()
    assert torch.equal(td_plain["position"], td_fine["position"])
    action = torch.rand(16, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    td_plain["action"], td_fine["action"] = action, action.clone()
    a, b = plain.step(td_plain)["next"], fine.step(td_fine)["next"]
    assert torch.equal(a["propel_velocity"], b["propel_velocity"])
    assert torch.equal(a["E_propel"], b["E_propel"])  # u_propel holds over the interval
    assert torch.allclose(a["position"], b["position"], atol=1e-3)
    assert not torch.equal(a["position"], b["position"])


def test_the_naive_energy_with_sub_steps_converges_to_the_integral():
    flow = DoubleGyre()
    start, goal = torch.tensor([[2.0, 1.0]]), torch.tensor([[0.25, 0.8]])

    def energy(dt, scheme, substeps):
        (traj,) = naive_trajectories(flow, start, goal, [10.0], dt, [0.0], scheme, substeps)
        return float(traj["E_propel"][-1])

    reference = energy(0.001, "rk4", 4)
    coarse, fine = energy(0.1, "euler", 1), energy(0.1, "rk4", 4)
    assert abs(fine - reference) < 1e-4 * reference < abs(coarse - reference)
