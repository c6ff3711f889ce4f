"""The live flow: agents ride the solver as it steps, all of them in one flow."""

import torch
from torchrl.envs.utils import check_env_specs

from migration.envs import MigrationEnv, TaskParams
from migration.flows.lbm import RayleighBenardSolver
from migration.flows.rayleigh_benard import LiveFlow, RecordedRayleighBenardConfig

TINY = dict(ra=1e5, resolution=16, allow_coarse=True, compile=False, stored_resolution=16)


def live(tmp_path, **overrides) -> LiveFlow:
    cfg = RecordedRayleighBenardConfig(
        **TINY, spinup=2.0, units="free_fall", cache_dir=str(tmp_path), mode="live", **overrides
    )
    return cfg.build(progress=False)


def test_live_flow_reads_the_solver_now_and_steps_it_with_the_agents(tmp_path):
    flow = live(tmp_path)
    assert isinstance(flow, LiveFlow)
    assert abs(flow.time_ff - 2.0) < 0.01  # after the spin-up, to a lattice step
    pos = torch.tensor([[0.5, 0.5], [1.5, 0.3]])
    before = flow.velocity(pos, torch.tensor([0.0, 7.0]))
    # one state for every agent, whatever its own time
    assert torch.equal(before, flow.velocity(pos, torch.tensor([3.0, 0.0])))
    # the same physics as the solver itself, stepped on by 0.5 free-fall times
    solver = RayleighBenardSolver(flow.solver.cfg)
    solver.load_state_dict(flow.solver.state_dict())
    flow.advance(0.5)
    solver.advance_to(flow.time_ff)
    expected = LiveFlow(solver, 1.0, 16).velocity(pos, torch.zeros(2))
    torch.testing.assert_close(flow.velocity(pos, torch.zeros(2)), expected)
    assert not torch.allclose(flow.velocity(pos, torch.zeros(2)), before)
    walls = torch.tensor([[0.0, 0.5], [1.0, 0.0], [2.0, 0.5], [1.0, 1.0]])
    assert flow.velocity(walls, torch.zeros(4)).abs().max() < 1e-6  # no-slip walls


def test_env_specs_hold_and_each_env_step_moves_the_live_flow_on(tmp_path):
    flow = live(tmp_path)
    task = TaskParams(start=(1.5, 0.8), goal=(0.25, 0.8), propel_max=0.02, dt=0.1, t_max=1.0)
    env = MigrationEnv(flow, task, num_agents=4)
    check_env_specs(env)
    start = flow.time_ff
    env.rollout(3)
    assert flow.time_ff > start + 0.25  # three steps of 0.1 after those of the spec check
