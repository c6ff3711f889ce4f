"""MigrationEnv: specs, kinematics, every reward branch (paper eqs. 2-5), resets, seeding."""

import math

import pytest
import torch
from torchrl.envs import check_env_specs

from migration.envs import ARRIVED, LEFT_DOMAIN, RUNNING, TIMED_OUT, MigrationEnv, TaskParams
from migration.flows import DoubleGyre
from migration.flows.base import Flow


class UniformFlow(Flow):
    """A constant velocity everywhere, for hand-checkable steps.

    By default on ``[0, 2] x [0, 1]``, not periodic, with a maximum speed of at least 1.
    """

    def __init__(self, u=(0.0, 0.0), length=2.0, height=1.0, max_speed=None, period=None):
        super().__init__()
        self.u = torch.tensor(u)
        self.length, self.height = length, height
        self._max_speed = max(float(self.u.norm()), 1.0) if max_speed is None else max_speed
        self._period = period

    @property
    def max_speed(self):
        return self._max_speed

    @property
    def period(self):
        return self._period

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


class WarmUniformFlow(UniformFlow):
    """A uniform flow with the temperature ``T = 0.2 y - 0.01 t``."""

    def temperature(self, pos, t):
        return 0.2 * pos[:, 1] - 0.01 * t


# Two agents that one step at rest (dt 0.1) in the flow (0.3, -0.4) carries to hand-picked
# states: (1.5, 0.3) at t = 5 and (2.25, 1.2) at t = 14.5, on [0, 3] x [0, 1.5] with a maximum
# speed of 0.8, a period of 4, the goal (0.75, 0.6) and t_max 20.
OBSERVED_FLOW = dict(u=(0.3, -0.4), length=3.0, height=1.5, max_speed=0.8, period=4.0)
OBSERVED_TASK = dict(goal=(0.75, 0.6), t_max=20.0, dt=0.1)
ARRIVE_AT = [[1.5, 0.3], [2.25, 1.2]], [5.0, 14.5]
ROOT_HALF = math.sqrt(0.5)
HAND_COLUMNS = {  # the observation's parts, in order, each [agent][column]
    "position 2x/L - 1, 2y/H - 1": [[0.0, -0.6], [0.5, 0.6]],
    "fluid velocity / max_speed": [[0.375, -0.5], [0.375, -0.5]],
    "time 2t/t_max - 1": [[-0.5], [0.45]],
    "goal vector (goal - x) / (L, H)": [[-0.25, 0.2], [-0.5, -0.4]],
    "phase cos, sin of 2 pi t / period": [[0.0, 1.0], [-ROOT_HALF, -ROOT_HALF]],  # 2.5, 7.25 pi
    "temperature 2 T": [[0.02], [0.19]],
}
# Released at flow-time offsets 1 and 2, the agents read the flow at t = 6 and 16.5; their own
# clock (position and time columns) is unchanged.
OFFSETS = (1.0, 2.0)
OFFSET_COLUMNS = {
    **HAND_COLUMNS,
    "phase cos, sin of 2 pi t / period": [[-1.0, 0.0], [ROOT_HALF, ROOT_HALF]],  # 3, 8.25 pi
    "temperature 2 T": [[0.0], [0.15]],
}
OPTIONS = {  # observe_goal, observe_phase, observe_temperature
    "plain": (False, False, False),
    "goal": (True, False, False),
    "phase": (False, True, False),
    "temperature": (False, False, True),
    "all": (True, True, True),
}


def observe_at_hand_picked_states(options, offsets=None):
    observe_goal, observe_phase, observe_temperature = OPTIONS[options]
    task = TaskParams(
        observe_goal=observe_goal,
        observe_phase=observe_phase,
        observe_temperature=observe_temperature,
        **OBSERVED_TASK,
    )
    release_offsets = None if offsets is None else torch.tensor(offsets)
    flow = WarmUniformFlow(**OBSERVED_FLOW)
    env = MigrationEnv(flow, task, num_agents=2, release_offsets=release_offsets)
    positions, times = ARRIVE_AT
    before = torch.tensor(positions) - 0.1 * torch.tensor(OBSERVED_FLOW["u"])
    nxt = step_from(env, before, torch.tensor(times) - 0.1, torch.zeros(2, 2))
    observation = nxt["observation"]
    parts = list(HAND_COLUMNS)
    parts = parts[:3] + [part for part, on in zip(parts[3:], OPTIONS[options], strict=True) if on]
    assert observation.shape == (2, env.observation_size)
    return observation, parts


def assert_columns(observation, parts, hand):
    widths = [len(hand[part][0]) for part in parts]
    assert observation.shape[-1] == sum(widths)
    for part, got in zip(parts, observation.split(widths, dim=-1), strict=True):
        expected = torch.tensor(hand[part])
        torch.testing.assert_close(got, expected, msg=lambda m, part=part: f"{part}: {m}")


@pytest.mark.parametrize("options", OPTIONS)
def test_every_observation_column_is_the_hand_computed_value(options):
    assert_columns(*observe_at_hand_picked_states(options), HAND_COLUMNS)


@pytest.mark.parametrize(
    "options",
    ["temperature", "phase"],
)
def test_a_release_at_a_flow_time_offset_observes_the_flow_at_that_time(options):
    assert_columns(*observe_at_hand_picked_states(options, OFFSETS), OFFSET_COLUMNS)


def test_a_released_agent_observes_the_double_gyre_at_its_start():
    """At t = 0 the gyre's velocity at (1, 0.5) is (0, -pi A); max_speed = pi A hypot(1, 1.5)."""
    env = make_env(DoubleGyre(A=0.1, eps=0.25), n=1, start=(1.0, 0.5), goal=(0.25, 0.8))
    observation = env.reset()["observation"][0]
    hand = [0.0, 0.0, 0.0, -1 / math.hypot(1.0, 1.5), -1.0, -0.375, 0.3]
    torch.testing.assert_close(observation, torch.tensor(hand))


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


# Four agents released at (1.975, 0.5) in still water: 0 and 1 push right (+0.01 a step) and
# leave the domain on the third step, 2 and 3 push left and keep running.
MERGE_TASK = dict(start=(1.975, 0.5), propel_max=0.1, dt=0.1, t_max=20.0)
PUSH = torch.tensor([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]])
ENDED, KEPT = torch.tensor([True, True, False, False]), torch.tensor([False, False, True, True])
MERGED_KEYS = ("position", "time", "E_propel", "E_total", "episode_return", "observation")


def push(td):
    return td.set("action", PUSH.clone())


def assert_released_afresh(env, td):
    """The agents of ENDED in ``td`` are at the start, at t = 0, with nothing spent or earned."""
    torch.testing.assert_close(td["position"][ENDED], env.start.expand(2, 2))
    for key in ("time", "E_propel", "E_total", "episode_return"):
        assert (td[key][ENDED] == 0).all(), key
    assert (td["outcome"][ENDED] == RUNNING).all()


def assert_kept(td, reference):
    """The agents of KEPT in ``td`` have exactly their state in ``reference``."""
    for key in (*MERGED_KEYS, "outcome", "released_at_start"):
        assert torch.equal(td[key][KEPT], reference[key][KEPT]), key


def test_agents_that_end_are_released_afresh_while_the_others_run_on():
    env = make_env(n=4, **MERGE_TASK)
    td = env.reset()
    for _ in range(3):
        stepped, td = env.step_and_maybe_reset(push(td))
    ended = stepped["next", "done"].squeeze(-1)
    assert torch.equal(ended, ENDED), "the setup: agents 0 and 1 leave on the third step"
    assert (stepped["next", "outcome"][ENDED] == LEFT_DOMAIN).all()
    running = stepped["next"]
    assert (running["time"][KEPT] == running["time"][KEPT][0]).all()
    assert float(running["time"][KEPT][0]) == pytest.approx(0.3)
    assert (running["episode_return"][KEPT] != 0).all() and (running["E_total"][KEPT] > 0).all()

    assert_released_afresh(env, td)
    assert_kept(td, running)
    assert not td["done"].any()
    # the running state a checkpoint keeps is the merged one, not the stepped one
    state = env.running_state()
    assert_released_afresh(env, state)
    assert_kept(state, running)
    for key in MERGED_KEYS:
        assert torch.equal(state[key], td[key]), key


def test_a_rollout_carries_running_agents_across_the_release_of_others():
    env = make_env(n=4, **MERGE_TASK)
    data = env.rollout(5, push, break_when_any_done=False)  # the release happens after step 3
    assert torch.equal(data["next", "done"][:, 2].squeeze(-1), ENDED)
    after = data[:, 3]
    assert_released_afresh(env, after)
    assert_kept(after, data[:, 2]["next"])
    # and the next step starts from there: the kept agents at t = 0.4, the released at t = 0.1
    torch.testing.assert_close(
        data[:, 3]["next", "time"].squeeze(-1), torch.tensor([0.1, 0.1, 0.4, 0.4])
    )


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
    task = dict(random_start_fraction=1.0, random_start_time=0.5, t_max=1.0)
    env = make_env(DoubleGyre(), n=8, **task)
    td = env.reset()
    ended = torch.zeros(8, dtype=torch.bool)
    for _ in range(27):  # episodes of 5 to 10 steps: every agent ends and is released again
        td["action"] = torch.rand(8, 2) * 2 - 1
        stepped, td = env.step_and_maybe_reset(td)
        ended |= stepped["next", "done"].squeeze(-1)
    assert ended.all() and (td["time"] > 0).any()
    saved, rng = env.running_state(), env.generator.get_state()
    for key in ("position", "time", "E_propel", "episode_return"):
        torch.testing.assert_close(saved[key], td[key])

    fresh = make_env(DoubleGyre(), n=8, **task)
    fresh.restore(saved)
    fresh.generator.set_state(rng)
    again = fresh.reset()
    for key in ("position", "time", "E_propel", "episode_return", "observation"):
        torch.testing.assert_close(again[key], td[key])
    assert not again["done"].any()
    # the next full reset draws new agents again
    assert not torch.equal(fresh.reset()["position"], again["position"])


# ------------------------------------------------------------------ random origins and goals
RIGHT_HALF, LEFT_HALF = (1.0, 0.0, 2.0, 1.0), (0.0, 0.0, 1.0, 1.0)


def inside_box(points, box):
    x0, y0, x1, y1 = box
    x, y = points.unbind(-1)
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


def test_random_pairs_are_drawn_inside_their_boxes_at_every_release():
    env = make_env(DoubleGyre(), n=500, start_box=RIGHT_HALF, goal_box=LEFT_HALF)
    td = env.reset()
    assert inside_box(td["position"], RIGHT_HALF).all()
    assert inside_box(td["goal"], LEFT_HALF).all()
    # spread over the boxes, not one point: each coordinate's spread is that of U[0, 1]
    assert (td["position"].std(0) > 0.25).all() and (td["goal"].std(0) > 0.25).all()
    again = env.reset()
    assert not torch.equal(again["goal"], td["goal"])  # drawn anew at each release


def test_random_pairs_leave_the_draws_of_the_default_task_unchanged():
    """The boxes' draws come after the others: the exploring starts (position and time) of an
    env with boxes are those of the same seed without them."""
    task = dict(random_start_fraction=0.5, random_start_time=0.5)
    plain = make_env(DoubleGyre(), n=256, **task).reset()
    boxed = make_env(DoubleGyre(), n=256, start_box=RIGHT_HALF, goal_box=LEFT_HALF, **task)
    boxed = boxed.reset()
    assert torch.equal(plain["released_at_start"], boxed["released_at_start"])
    exploring = ~plain["released_at_start"].squeeze(-1)
    assert exploring.any()
    assert torch.equal(plain["position"][exploring], boxed["position"][exploring])
    assert torch.equal(plain["time"], boxed["time"])
    assert (plain["goal"] == torch.tensor([0.25, 0.8])).all()  # the task's goal, per agent


def test_each_agent_observes_and_is_rewarded_for_its_own_goal():
    """Two agents at rest in still fluid, each 0.01 from its own goal: both arrive."""
    env = make_env(n=2, start_box=RIGHT_HALF, goal_box=LEFT_HALF, observe_goal=True)
    td = env.reset()
    goal = td["goal"]
    td["position"] = goal + torch.tensor([0.01, 0.0])
    td["action"] = torch.zeros(2, 2)
    out = env.step(td)["next"]
    assert (out["outcome"] == ARRIVED).all()
    torch.testing.assert_close(out["observation"][:, 5:7], (goal - out["position"]) / env.domain)
    torch.testing.assert_close(out["goal"], goal)


def test_a_partial_reset_draws_new_pairs_only_for_the_released_agents():
    env = make_env(DoubleGyre(), n=4, start_box=RIGHT_HALF, goal_box=LEFT_HALF)
    td = env.reset()
    before = td.clone()  # reset(td) writes into td
    td["_reset"] = torch.tensor([[True], [False], [True], [False]])
    again = env.reset(td)
    kept, released = torch.tensor([1, 3]), torch.tensor([0, 2])
    torch.testing.assert_close(again["goal"][kept], before["goal"][kept])
    torch.testing.assert_close(again["position"][kept], before["position"][kept])
    assert (again["goal"][released] != before["goal"][released]).all()
    assert inside_box(again["goal"], LEFT_HALF).all()


def test_fixed_release_pairs_are_used_as_given_at_every_release():
    starts = torch.tensor([[1.5, 0.5], [1.9, 0.1]])
    goals = torch.tensor([[0.2, 0.2], [0.8, 0.9]])
    env = MigrationEnv(
        DoubleGyre(), TaskParams(goal_box=LEFT_HALF), num_agents=2, release_pairs=(starts, goals)
    )
    for _ in range(2):
        td = env.reset()
        torch.testing.assert_close(td["position"], starts)
        torch.testing.assert_close(td["goal"], goals)
