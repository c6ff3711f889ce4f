"""MigrationEnv: specs, kinematics, every reward branch (paper eqs. 2-5), resets, seeding."""

import math

import pytest
import torch
from torchrl.envs import check_env_specs

from migration.envs import ARRIVED, LEFT_DOMAIN, RUNNING, TIMED_OUT, MigrationEnv, TaskParams
from migration.flows import DoubleGyre
from migration.flows.base import Flow


class UniformFlow(Flow):
    """A constant velocity everywhere, for hand-checkable steps."""

    length, height = 2.0, 1.0

    def __init__(self, u=(0.0, 0.0)):
        super().__init__()
        self.u = torch.tensor(u)

    @property
    def max_speed(self):
        return max(float(self.u.norm()), 1.0)

    def velocity(self, pos, t):
        return self.u.to(pos).expand_as(pos).clone()


def make_env(flow=None, n=1, **task):
    return MigrationEnv(flow or UniformFlow(), TaskParams(**task), num_agents=n)


def step_from(env, position, time, action):
    """One step from hand-made states: position [N, 2], time [N], action [N, 2]."""
    td = env.reset()
    td["position"] = torch.as_tensor(position, dtype=torch.float32)
    td["time"] = torch.as_tensor(time, dtype=torch.float32).reshape(-1, 1)
    td["action"] = torch.as_tensor(action, dtype=torch.float32)
    return env.step(td)["next"]


@pytest.mark.parametrize("n", [1, 64])
def test_check_env_specs(n):
    check_env_specs(make_env(DoubleGyre(), n=n, random_start_fraction=0.5))


@pytest.mark.parametrize("observe_goal, observe_phase, size", [(False, False, 5), (True, True, 9)])
def test_observation_layout_and_normalisation(observe_goal, observe_phase, size):
    env = make_env(
        DoubleGyre(),
        n=256,
        random_start_fraction=1.0,
        observe_goal=observe_goal,
        observe_phase=observe_phase,
    )
    td = env.reset()
    assert td["observation"].shape == (256, size)
    assert td["observation"].abs().max() <= 1.0 + 1e-6
    x_scaled = td["observation"][:, 0]
    torch.testing.assert_close(x_scaled, td["position"][:, 0] - 1.0)  # 2x/2 - 1


def test_kinematics_and_energy_integrals():
    env = make_env(UniformFlow((0.05, -0.02)), propel_max=0.1, dt=0.1)
    nxt = step_from(env, [[1.0, 0.5]], [0.0], [[-1.0, 0.5]])
    u_propel = torch.tensor([-0.1, 0.05])
    u_agent = torch.tensor([0.05, -0.02]) + u_propel
    torch.testing.assert_close(nxt["position"][0], torch.tensor([1.0, 0.5]) + 0.1 * u_agent)
    torch.testing.assert_close(nxt["E_propel"][0, 0], 0.1 * 0.5 * u_propel.square().sum())
    torch.testing.assert_close(nxt["E_total"][0, 0], 0.1 * 0.5 * u_agent.square().sum())
    torch.testing.assert_close(nxt["time"][0, 0], torch.tensor(0.1))


def test_actions_are_clipped_to_the_propulsion_bound():
    env = make_env(propel_max=0.1)
    nxt = step_from(env, [[1.0, 0.5]], [0.0], [[5.0, -5.0]])
    torch.testing.assert_close(nxt["propel_velocity"][0], torch.tensor([0.1, -0.1]))


E = 0.5 * 2 * 0.1**2  # e_basic = e_max for propel_max = 0.1


@pytest.mark.parametrize(
    "case, flow_u, position, time, action, expected_reward, outcome",
    [
        # closer to the goal (0.25, 0.8), along the flow, half thrust on x:
        # r_s = e_basic, r_e = e_basic + e_max - e
        (
            "closer, aligned",
            (-0.1, 0.0),
            [1.0, 0.8],
            0.0,
            [-0.5, 0.0],
            E + E + (E - 0.5 * 0.05**2),
            RUNNING,
        ),
        # farther from the goal, against the flow: r_s = 0, r_e = -(e_basic + e)
        (
            "farther, against",
            (-0.05, 0.0),
            [1.0, 0.8],
            0.0,
            [1.0, 0.0],
            0.0 - (E + 0.5 * 0.1**2),
            RUNNING,
        ),
        # no propulsion counts as aligned and costs nothing: r_e = 2 e_max; drifting away: r_s = 0
        ("drift away", (0.1, 0.0), [1.0, 0.8], 0.0, [0.0, 0.0], 2 * E, RUNNING),
        # left the domain: r_s = -10 (r_e still counts)
        (
            "left",
            (0.0, 0.0),
            [1.995, 0.5],
            0.0,
            [1.0, 0.0],
            -10.0 + (2 * E - 0.5 * 0.1**2),
            LEFT_DOMAIN,
        ),
        # arrived within delta_0 at t = 5.1: r_h = eps (t_max - t) = 1.0 * (20 - 5.1)
        (
            "arrived",
            (0.0, 0.0),
            [0.29, 0.8],
            5.0,
            [-1.0, 0.0],
            E + (2 * E - 0.5 * 0.1**2) + 14.9,
            ARRIVED,
        ),
        # t reaches t_max at rest (distance unchanged, r_s = 0): r_h = -5
        ("timeout", (0.0, 0.0), [1.0, 0.5], 19.9, [0.0, 0.0], 2 * E - 5.0, TIMED_OUT),
    ],
)
def test_every_reward_branch(case, flow_u, position, time, action, expected_reward, outcome):
    env = make_env(UniformFlow(flow_u), propel_max=0.1, dt=0.1, t_max=20.0, time_bonus=1.0)
    nxt = step_from(env, [position], [time], [action])
    assert nxt["reward"][0, 0].item() == pytest.approx(expected_reward, abs=1e-5), case
    assert nxt["outcome"][0, 0].item() == outcome, case
    assert nxt["terminated"][0, 0].item() == (outcome in (ARRIVED, LEFT_DOMAIN)), case
    assert nxt["truncated"][0, 0].item() == (outcome == TIMED_OUT), case
    assert nxt["done"][0, 0].item() == (outcome != RUNNING), case


def test_reward_coefficients_come_from_the_task():
    env = make_env(out_of_domain_reward=-3.0, timeout_reward=-1.0, time_bonus=2.0, t_max=10.0)
    left = step_from(env, [[1.995, 0.5]], [0.0], [[1.0, 0.0]])
    assert left["reward"][0, 0].item() == pytest.approx(-3.0 + E - 0.5 * 0.1**2 + E, abs=1e-5)
    arrived = step_from(env, [[0.29, 0.8]], [1.0], [[-1.0, 0.0]])
    assert arrived["reward"][0, 0].item() == pytest.approx(
        E + 2 * E - 0.005 + 2.0 * (10.0 - 1.1), abs=1e-4
    )


def test_partial_reset_leaves_the_other_agents_untouched():
    env = make_env(DoubleGyre(), n=8, random_start_fraction=1.0)
    td = env.rollout(5, break_when_any_done=False)[:, -1]["next"].clone()
    before = td.clone()
    mask = torch.zeros(8, 1, dtype=torch.bool)
    mask[[1, 4]] = True
    td["_reset"] = mask
    after = env.reset(td)
    keep = ~mask.squeeze(-1)
    for key in ("position", "time", "E_propel", "E_total", "observation"):
        torch.testing.assert_close(after[key][keep], before[key][keep])
        assert not torch.equal(after[key][~keep], before[key][~keep]) or key == "E_propel"
    assert (after["time"][~keep] == 0).all()
    assert (after["E_total"][~keep] == 0).all()


def test_exploring_starts_and_fixed_start():
    env = make_env(DoubleGyre(), n=1000, random_start_fraction=0.0)
    td = env.reset()
    assert (td["position"] == torch.tensor([2.0, 1.0])).all()
    assert td["released_at_start"].all()
    env = make_env(DoubleGyre(), n=1000, random_start_fraction=0.5)
    td = env.reset()
    share = td["released_at_start"].float().mean().item()
    assert 0.4 < share < 0.6
    inside = env.flow.inside(td["position"])
    assert inside.all()


def test_seeding_is_reproducible():
    def releases(seed):
        env = make_env(DoubleGyre(), n=16, random_start_fraction=1.0)
        env.set_seed(seed)
        return env.reset()["position"]

    assert torch.equal(releases(3), releases(3))
    assert not torch.equal(releases(3), releases(4))


def test_batched_step_equals_single_agent_steps():
    flow = DoubleGyre()
    batch = make_env(flow, n=4, random_start_fraction=1.0)
    td = batch.reset()
    td["action"] = torch.rand(4, 2) * 2 - 1
    out = batch.step(td.clone())["next"]
    for i in range(4):
        single = make_env(flow, n=1)
        one = single.reset()
        for key in ("position", "time", "action", "E_propel", "E_total"):
            one[key] = td[key][i : i + 1]
        got = single.step(one)["next"]
        torch.testing.assert_close(got["position"], out["position"][i : i + 1])
        torch.testing.assert_close(got["reward"], out["reward"][i : i + 1])


def test_time_limit_counts_steps_exactly():
    """An agent at rest on the stagnation corner (2, 1) times out after t_max / dt steps."""
    env = make_env(DoubleGyre(), n=2, dt=0.1, t_max=2.0)

    def rest(td):
        return td.set("action", torch.zeros(2, 2))

    data = env.rollout(100, rest, break_when_any_done=True)
    assert data.shape[-1] == 20  # 2.0 / 0.1 steps, despite float round-off in t
    assert math.isclose(float(data["next", "time"][0, -1]), 2.0, rel_tol=1e-5)
    assert (data["next", "outcome"][:, -1] == TIMED_OUT).all()


def test_running_state_restores_every_agent_exactly():
    env = make_env(DoubleGyre(), n=8, random_start_fraction=1.0)
    td = env.reset()
    for _ in range(30):  # some agents end and are released again on the way
        td["action"] = torch.rand(8, 2) * 2 - 1
        td = env.step_and_maybe_reset(td)[1]
    saved, rng = env.running_state(), env.generator.get_state()
    for key in ("position", "time", "E_propel", "episode_return"):
        torch.testing.assert_close(saved[key], td[key])

    fresh = make_env(DoubleGyre(), n=8, random_start_fraction=1.0)
    fresh.restore(saved)
    fresh.generator.set_state(rng)
    again = fresh.reset()
    for key in ("position", "time", "E_propel", "episode_return", "observation"):
        torch.testing.assert_close(again[key], td[key])
    assert not again["done"].any()
    # the next full reset draws new agents again
    assert not torch.equal(fresh.reset()["position"], again["position"])
