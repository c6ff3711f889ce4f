"""The least energy by collocation and direct shooting (migration.least_energy) against known
optima, the command that adds it to a run (migration.optimal), and the FTLE field
(migration.flows.lyapunov) of the steady double gyre."""

import json
import math
import shutil

import pytest
import torch

from migration import optimal
from migration.agents.naive import naive_trajectories
from migration.envs import MigrationEnv, TaskParams
from migration.flows import DoubleGyre
from migration.flows.lyapunov import ftle_field
from migration.least_energy import (
    ShootingSettings,
    collocate,
    least_energy,
    naive_guess,
    released,
    shoot,
    step_length,
)
from tests.conftest import run_in_process
from tests.test_env import UniformFlow

FAST = ShootingSettings(restarts=4, iterations=60)


def straight_line_optimum(start, goal, current, time, radius):
    """Constant propulsion along the straight line to the nearest point of the goal's disc, in
    the frame moving with a uniform current: ``E = (|goal - start - T U| - delta_0)^2 / 2T``."""
    gap = torch.tensor(goal) - torch.tensor(start) - time * torch.tensor(current)
    return (float(gap.norm()) - radius) ** 2 / (2 * time)


def uniform_env(current, propel_max=1.0):
    flow = UniformFlow(u=current, length=4.0, height=2.0)
    task = TaskParams(start=(3.0, 1.0), goal=(1.0, 1.0), propel_max=propel_max, t_max=100.0)
    return MigrationEnv(flow, task, num_agents=1)


@pytest.mark.parametrize(("integrator", "substeps"), [("euler", 1), ("rk4", 4)])
def test_the_rollout_is_the_environments_own_step(integrator, substeps):
    """Positions to the bit; the energy summed in another order, to float32 rounding."""
    task = TaskParams(integrator=integrator, substeps=substeps)
    env = MigrationEnv(DoubleGyre(), task, num_agents=3)
    actions = 2 * torch.rand(3, 20, 2, generator=torch.Generator().manual_seed(0)) - 1
    rollout = shoot(env, actions, torch.full((3,), 20), margin=0.0)
    state = env.release_state()
    for k in range(20):
        state = env.advance_state(state, actions[:, k])
        distance = (state["position"] - state["goal"]).norm(dim=-1)
        torch.testing.assert_close(rollout.energy[:, k], state["E_propel"][:, 0])
        assert torch.equal(rollout.distance[:, k], distance)


@pytest.mark.parametrize(("integrator", "substeps"), [("euler", 1), ("rk4", 4)])
def test_the_collocations_defects_vanish_on_the_environments_own_path(integrator, substeps):
    """The collocation's step is the environment's: zero defects on its path, to float32
    rounding (of positions of order 1, in units of one step of full propulsion, 0.01)."""
    task = TaskParams(integrator=integrator, substeps=substeps)
    env = MigrationEnv(DoubleGyre(), task, num_agents=3)
    actions = 2 * torch.rand(3, 20, 2, generator=torch.Generator().manual_seed(0)) - 1
    state = release = env.release_state()
    path = []
    for k in range(20):
        state = env.advance_state(state, actions[:, k])
        path.append(state["position"])
    positions = torch.cat([release["position"][:, None], torch.stack(path, 1)], 1)  # [3, 21, 2]
    increments = positions.diff(dim=1) / step_length(task)
    terms = collocate(env, release, actions, increments, torch.full((3,), 20), margin=0.0)
    assert float(terms.defect.abs().max()) < 1e-3
    # a step off the path is a defect of its size there
    increments[:, 5, 0] += 0.5
    moved = collocate(env, release, actions, increments, torch.full((3,), 20), margin=0.0)
    assert torch.allclose(moved.defect[:, 5, 0], torch.full((3,), 0.5), atol=1e-3)


def test_in_a_still_fluid_the_optimum_is_constant_propulsion_along_the_line():
    env = uniform_env((0.0, 0.0))
    result = least_energy(env, torch.tensor([50]), FAST)
    expected = straight_line_optimum((3.0, 1.0), (1.0, 1.0), (0.0, 0.0), 5.0, 0.05)
    assert abs(float(result.energy[0]) / expected - 1) < 0.01
    assert int(result.steps[0]) == 50


def test_across_a_uniform_current_the_optimum_heads_for_the_drifted_goal():
    env = uniform_env((0.0, 0.1))
    result = least_energy(env, torch.tensor([40]), FAST)
    expected = straight_line_optimum((3.0, 1.0), (1.0, 1.0), (0.0, 0.1), 4.0, 0.05)
    assert abs(float(result.energy[0]) / expected - 1) < 0.01
    # the propulsion is constant: against the current, toward the goal
    used = result.actions[0, : int(result.steps[0])]
    assert float(used.std(0).max()) < 0.05


def test_the_optimum_is_never_above_the_naive_agents_energy():
    env = MigrationEnv(DoubleGyre(), TaskParams(propel_max=1.0), num_agents=1)
    steps = torch.tensor([60, 90, 120])
    three = released(env, torch.zeros(3, dtype=torch.long))
    result = least_energy(
        three, steps, ShootingSettings(restarts=2, iterations=2), [naive_guess(three, steps)]
    )
    naive = naive_trajectories(
        env.flow,
        torch.tensor([[2.0, 1.0]] * 3),
        torch.tensor([[0.25, 0.8]] * 3),
        [6.0, 9.0, 12.0],
        0.1,
        [0.0] * 3,
    )
    for energy, trajectory in zip(result.energy.tolist(), naive, strict=True):
        assert energy <= float(trajectory["E_propel"][-1])


def test_restarts_from_the_naive_control_and_at_random_agree_on_the_default_task():
    env = MigrationEnv(DoubleGyre(), TaskParams(), num_agents=1)  # the paper's task
    steps = torch.tensor([120])  # T = 12, about the trained agents' arrival
    settings = ShootingSettings(restarts=6, iterations=300, polish=10)
    result = least_energy(env, steps, settings, [naive_guess(env, steps)])
    from_naive = float(result.restart_energy[0, 0])
    from_random = float(result.restart_energy[0, 1:].nan_to_num(math.inf).min())
    assert math.isfinite(from_naive) and math.isfinite(from_random)
    assert abs(from_naive / from_random - 1) < 0.02


def test_at_eps_0_the_forward_ftle_ridge_is_the_separatrix_x_1():
    field = ftle_field(DoubleGyre(eps=0.0), [0.0], horizon=10.0, nx=65)
    forward = field.forward[0]  # [ny, nx]
    inside = forward[4:-4, 3:-3]  # away from the walls, where the differences are one-sided
    ridge = field.x[3:-3][inside.argmax(dim=1)]  # [rows]
    spacing = float(field.x[1] - field.x[0])
    assert float((ridge - 1.0).abs().max()) <= spacing


def test_the_optimal_command_adds_the_gap_to_the_run_metrics(carried_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(carried_run, run)  # every episode arrives
    result = run_in_process(
        "migration.optimal", str(run), "--restarts", "2", "--iterations", "1", "--curve-points", "2"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    metrics = json.loads((run / "eval" / "metrics.json").read_text())
    optimal = metrics["optimal"]
    assert len(optimal["episodes"]["E_optimal"]) == metrics["episodes"]
    assert "episodes" in metrics and "optimality_gap" in metrics
    for found, smart in zip(
        optimal["episodes"]["E_optimal"], optimal["episodes"]["E_smart"], strict=True
    ):  # the policy's own actions are a guess: the least energy is never above its energy
        assert found is None or found <= smart * (1 + 1e-5)
    assert len(optimal["energy_time"]["T"]) >= 2
    assert (run / "eval" / "optimal.csv").is_file()


def test_a_bad_argument_is_refused_by_name_before_any_work(capsys):
    with pytest.raises(SystemExit):
        optimal.main(["somewhere", "--iterations", "0"])
    assert "argument --iterations: '0' is not allowed: an integer in 1..100000" in (
        capsys.readouterr().err
    )
