"""Metrics: the angle correlation of eq. 9 and the naive agent's energies."""

import math

import pytest
import torch

from migration.agents.naive import naive_trajectory
from migration.metrics import angle_correlation, circular_correlation
from tests.test_env import UniformFlow


def unit(theta: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.cos(theta), torch.sin(theta)], -1)


# Fluid angles 0.2 ... 1.2 rad from +x: away from zero, so that a correlation of the angles
# without their means subtracted gives other values than eq. 9 (a Pearson correlation).
THETA_FLUID = torch.linspace(0.2, 1.2, 50, dtype=torch.float64)


@pytest.mark.parametrize(
    "theta_propel, expected",
    [
        (THETA_FLUID, 1.0),  # the same turns
        (THETA_FLUID - 0.5, 1.0),  # the same turns, 0.5 rad to the right: uncentred 0.84
        (1.4 - THETA_FLUID, -1.0),  # mirrored turns over the same angles: uncentred +0.70
    ],
    ids=["aligned", "aligned, turned", "opposed"],
)
def test_angle_correlation_of_aligned_and_opposed_turns(theta_propel, expected):
    u_fluid = 0.3 * unit(THETA_FLUID)
    assert angle_correlation(0.1 * unit(theta_propel), u_fluid) == pytest.approx(expected)


def test_angle_correlation_of_unrelated_directions_is_small():
    """Independent angles, both 0.5 ... 1.5 rad from +x, of unrelated speeds: C ~ 0 (an
    uncentred correlation would give 0.92)."""
    gen = torch.Generator().manual_seed(0)
    theta_a, theta_b = 0.5 + torch.rand(2, 20000, generator=gen, dtype=torch.float64)
    speed_a, speed_b = 0.1 + torch.rand(2, 20000, 1, generator=gen, dtype=torch.float64)
    assert abs(angle_correlation(speed_a * unit(theta_a), speed_b * unit(theta_b))) < 0.03


def leftward_route(samples: int = 400) -> tuple[torch.Tensor, torch.Tensor]:
    """Fluid heading left (angles pi - 0.1 ... pi + 0.5) and a propulsion turned 0.3 rad from it."""
    gen = torch.Generator().manual_seed(1)
    theta_f = math.pi - 0.1 + 0.6 * torch.rand(samples, generator=gen)
    theta_p = theta_f - 0.3
    return 0.1 * unit(theta_p), 0.3 * unit(theta_f)


def test_angle_correlation_does_not_change_when_the_task_is_mirrored_or_rotated():
    u_propel, u_fluid = leftward_route()
    heading = torch.tensor([-1.75, -0.2])  # (2, 1) -> (0.25, 0.8)
    c = angle_correlation(u_propel, u_fluid, heading)
    assert c == pytest.approx(1.0)  # the propulsion follows the current at a fixed angle
    mirror = torch.tensor([-1.0, 1.0])  # x -> -x
    assert angle_correlation(u_propel * mirror, u_fluid * mirror, heading * mirror) == (
        pytest.approx(c, abs=1e-9)
    )
    turn = torch.tensor([[0.0, -1.0], [1.0, 0.0]])  # +90 degrees
    assert angle_correlation(u_propel @ turn.T, u_fluid @ turn.T, heading @ turn.T) == (
        pytest.approx(c, abs=1e-9)
    )


def test_lab_frame_angle_correlation_breaks_on_a_route_along_the_branch_cut():
    u_propel, u_fluid = leftward_route()
    # the same motion measured from +x: angles wrap between -pi and pi and C collapses,
    # while the mirrored task (heading right, away from the cut) keeps it
    lab = angle_correlation(u_propel, u_fluid)
    mirror = torch.tensor([-1.0, 1.0])
    lab_mirrored = angle_correlation(u_propel * mirror, u_fluid * mirror)
    assert lab < 0.5
    assert lab_mirrored == pytest.approx(1.0)


def test_naive_agent_in_still_fluid_spends_half_speed_squared_times_time():
    start, goal = torch.tensor([2.0, 1.0]), torch.tensor([0.25, 0.8])
    traj = naive_trajectory(UniformFlow((0.0, 0.0)), start, goal, total_time=10.0, dt=0.1)
    speed = float((goal - start).norm()) / 10.0
    assert float(traj["E_propel"][-1]) == pytest.approx(0.5 * speed**2 * 10.0, rel=1e-5)
    torch.testing.assert_close(traj["position"][-1], goal)
    assert len(traj["time"]) == 101 and math.isclose(float(traj["time"][-1]), 10.0, rel_tol=1e-6)


def test_naive_agent_against_a_uniform_current_pays_for_it():
    start, goal = torch.tensor([2.0, 0.5]), torch.tensor([0.0, 0.5])
    with_current = naive_trajectory(UniformFlow((0.1, 0.0)), start, goal, 10.0, 0.1)
    u_propel = torch.tensor([-0.2 - 0.1, 0.0])  # u_agent - u_fluid
    assert float(with_current["E_propel"][-1]) == pytest.approx(
        0.5 * float(u_propel.square().sum()) * 10.0, rel=1e-5
    )
    assert float(with_current["E_total"][-1]) == pytest.approx(0.5 * 0.2**2 * 10.0, rel=1e-5)


def test_a_policy_with_nan_actions_is_reported_not_scored():
    from migration.agents.sac import make_actor
    from migration.envs import MigrationEnv, TaskParams
    from migration.flows import DoubleGyre
    from migration.rollouts import evaluate_policy

    env = MigrationEnv(DoubleGyre(), TaskParams(), num_agents=1)
    actor = make_actor(env.observation_size, env.action_spec_unbatched, [8])
    with torch.no_grad():
        for param in actor.parameters():
            param.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="NaN"):
        evaluate_policy(env, actor)


def _unit(theta: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.cos(theta), torch.sin(theta)], -1)


def test_circular_correlation_is_one_for_identical_and_minus_one_for_mirrored_angles():
    gen = torch.Generator().manual_seed(3)
    theta = 0.9 + 0.8 * torch.randn(300, generator=gen)  # a spread around 0.9 rad, past +-pi
    assert circular_correlation(0.2 * _unit(theta), _unit(theta)) == pytest.approx(1.0)
    assert circular_correlation(_unit(-theta), _unit(theta)) == pytest.approx(-1.0)


def test_circular_correlation_does_not_depend_on_where_angles_wrap():
    gen = torch.Generator().manual_seed(4)
    theta_f = math.pi + 0.4 * torch.randn(500, generator=gen)  # heading left, across the cut
    theta_p = theta_f + 0.3 * torch.randn(500, generator=gen)  # following it, with scatter
    c = circular_correlation(_unit(theta_p), _unit(theta_f))
    assert 0.5 < c < 1.0
    for turn in (0.7, math.pi / 2, 2.5):
        rotated = circular_correlation(_unit(theta_p + turn), _unit(theta_f + turn))
        assert rotated == pytest.approx(c, abs=1e-6)  # float32 angles
    # Pearson's eq. 9 from +x sees the same motion scattered between -pi and pi
    assert angle_correlation(_unit(theta_p), _unit(theta_f)) < c - 0.2


def test_the_evaluation_rollout_is_torchrls_up_to_each_agents_first_done():
    """Agents released over the domain end at different steps (out of the domain, at the time
    limit): each one's steps up to its first done are those of TorchRL's rollout that stops
    when all are done, and the rollout stops at the same step."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from migration.agents.sac import make_actor
    from migration.envs import MigrationEnv, TaskParams
    from migration.flows import DoubleGyre
    from migration.rollouts import rollout_until_all_done

    task = TaskParams(t_max=6.0, propel_max=0.5, random_start_fraction=1.0)
    env = MigrationEnv(DoubleGyre(), task, num_agents=16)
    torch.manual_seed(0)
    actor = make_actor(env.observation_size, env.action_spec_unbatched, [8])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        env.set_seed(0)
        ours = rollout_until_all_done(env, actor, max_steps=60)
        env.set_seed(0)
        torchrl = env.rollout(60, actor, break_when_any_done=False, break_when_all_done=True)
    assert ours.shape == torchrl.shape
    done = ours["next", "done"].squeeze(-1)  # [N, K]
    first_done = done.int().argmax(1)
    assert done.any(1).all() and len(set(first_done.tolist())) > 3  # ends at several steps
    for agent, last in enumerate(first_done.tolist()):
        ours_agent = ours[agent, : last + 1].exclude("_step")
        torchrl_agent = torchrl[agent, : last + 1].exclude("_step")
        assert set(ours_agent.keys(True, True)) == set(torchrl_agent.keys(True, True))
        assert (ours_agent == torchrl_agent).all()
