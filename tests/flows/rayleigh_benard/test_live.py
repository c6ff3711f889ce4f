"""The live flow: a recording made as it is read, each agent at its own flow time, the
evaluations on a solver of their own, and the same numbers as the recording of its config."""

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from migration.envs import MigrationEnv, TaskParams
from migration.flows.lbm import RayleighBenardSolver
from migration.flows.rayleigh_benard import LiveFlow, RecordedFlow
from migration.rollouts import evaluate_policy
from tests.flows.rayleigh_benard.helpers import tiny

POSITIONS = torch.tensor([[0.5, 0.5], [1.5, 0.3], [1.0, 0.8]])


@pytest.fixture(scope="module")
def flows(tmp_path_factory) -> tuple[RecordedFlow, LiveFlow]:
    """The tiny recording (1 free-fall time, 11 snapshots) and the live flow of its config,
    from the same cached spin-up."""
    cache = tmp_path_factory.mktemp("live")
    recorded = tiny(cache, units="free_fall").build(progress=False)
    live = tiny(cache, units="free_fall", mode="live").build(progress=False)
    return recorded, live


def test_the_live_flow_steps_its_solver_to_the_times_read(flows):
    _, live = flows
    flow = live.replica()  # steps a solver of its own
    assert isinstance(flow, LiveFlow) and flow.count == 1
    start = flow.time_ff
    assert abs(start - 1.0) < 0.01  # after the spin-up, to a lattice step
    flow.velocity(POSITIONS, torch.tensor([0.0, 0.05, 0.35]))
    assert flow.count == 5 and flow.time_ff == pytest.approx(1.4, abs=0.01)  # snapshot 4
    # snapshot 3 is the solver's own state at spinup + 3 intervals
    solver = RayleighBenardSolver(flow.solver.cfg)
    solver.load_state_dict(flow.start_state)
    solver.advance_to(1.0 + 3 * 0.1)
    expected = LiveFlow(solver, 1.0, 8).velocity(POSITIONS, torch.zeros(3))
    torch.testing.assert_close(flow.velocity(POSITIONS, torch.full((3,), 0.3)), expected)
    walls = torch.tensor([[0.0, 0.5], [1.0, 0.0], [2.0, 0.5], [1.0, 1.0]])
    assert flow.velocity(walls, torch.full((4,), 0.2)).abs().max() < 1e-6  # no-slip walls
    with pytest.raises(ValueError, match="before its start"):
        flow.velocity(POSITIONS, torch.full((3,), -1.0))


def test_a_replica_starts_from_the_same_state_and_leaves_the_original_alone(flows):
    _, live = flows
    flow = live.replica()
    flow.velocity(POSITIONS, torch.full((3,), 0.5))
    other = flow.replica()
    assert other.count == 1 and flow.count == 7  # snapshots 0..6: 0.5 and the one after
    assert other.max_speed == flow.max_speed == live.max_speed
    torch.testing.assert_close(
        other.velocity(POSITIONS, torch.full((3,), 0.5)),
        flow.velocity(POSITIONS, torch.full((3,), 0.5)),
    )


def test_training_agents_ride_the_flow_from_its_clock_and_each_step_moves_it_on():
    class Still(LiveFlow):  # the clock alone: no solver
        def __init__(self):
            torch.nn.Module.__init__(self)
            self.clock, self.length, self.height = 0.0, 2.0, 1.0

        max_speed = 1.0

        def velocity(self, pos, t):
            return torch.zeros_like(pos)

    flow = Still()
    task = TaskParams(start=(1.5, 0.8), goal=(0.25, 0.8), dt=0.1, t_max=1.0)
    env = MigrationEnv(flow, task, num_agents=4)
    env.rollout(3)
    assert flow.clock == pytest.approx(0.3)
    assert torch.allclose(env.reset()["flow_time_offset"], torch.tensor(0.3))
    fixed = MigrationEnv(flow, task, num_agents=2, release_offsets=torch.tensor([0.0, 0.5]))
    assert fixed.reset()["flow_time_offset"][:, 0].tolist() == [0.0, 0.5]  # honoured as given


def toward_goal(tensordict):
    """Straight at the goal at full propulsion, from the observation's vector to the goal."""
    to_goal = tensordict["observation"][:, 5:7]
    tensordict["action"] = to_goal / to_goal.abs().amax(-1, keepdim=True).clamp_min(1e-9)
    return tensordict


def test_a_live_evaluation_agrees_with_the_recorded_one_of_the_same_flow_window(flows):
    recorded, live = flows
    task = TaskParams(
        start=(1.2, 0.4), goal=(0.9, 0.6), propel_max=1.0, dt=0.05, t_max=0.5, substeps=2
    )
    offsets = torch.tensor([0.0, 0.25, 0.5])  # releases over the 1 free-fall time recorded
    results = []
    for flow in (recorded, live.replica()):
        env = MigrationEnv(flow, task, num_agents=3, release_offsets=offsets)
        observation = env.reset()["observation"]
        results.append((observation, evaluate_policy(env, toward_goal)))
    (obs_rec, rec), (obs_live, lv) = results
    # the observation's velocity is scaled alike: by the recording's largest node speed
    assert lv.flow.max_speed == pytest.approx(rec.flow.max_speed)
    torch.testing.assert_close(obs_live, obs_rec, atol=2e-3, rtol=0)
    # the recording stores float16: its values agree with the live float32 fields to ~1e-3
    for smart_rec, smart_live in zip(rec.smart, lv.smart, strict=True):
        assert smart_rec["outcome"] == smart_live["outcome"] == "arrived"
        assert float(smart_rec["time"][-1]) == pytest.approx(float(smart_live["time"][-1]))
        torch.testing.assert_close(smart_live["position"], smart_rec["position"], atol=2e-3, rtol=0)
    for key in ("E_propel_smart", "E_propel_naive", "energy_ratio"):
        assert lv.metrics[key] == pytest.approx(rec.metrics[key], rel=1e-2), key
    # the naive agents read the flow at their own releases: three releases, three energies
    naive = [float(ep["E_propel"][-1]) for ep in lv.naive]
    assert len(set(naive)) == 3


def test_env_specs_hold_in_the_live_flow(flows):
    _, live = flows
    task = TaskParams(start=(1.5, 0.8), goal=(0.25, 0.8), propel_max=0.02, dt=0.1, t_max=1.0)
    check_env_specs(MigrationEnv(live.replica(), task, num_agents=4))
