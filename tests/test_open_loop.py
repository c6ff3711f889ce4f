"""The open-loop reference: replaying a schedule and the cross-entropy search on the real reward."""

import json
import subprocess
import sys

import pytest
import torch

from migration.rollouts import evaluate_policy
from migration.schedule_search import OpenLoopPolicy, SearchSettings, cross_entropy_search
from tests.conftest import ROOT, run_in_process
from tests.test_env import UniformFlow, make_env

STILL_WATER = dict(start=(1.0, 0.5), goal=(0.5, 0.5), t_max=10.0, dt=0.1)


def test_a_replayed_schedule_moves_the_agent_as_the_kinematics_say():
    env = make_env(UniformFlow((0.02, 0.0)), n=1, start=(1.0, 0.5), goal=(0.2, 0.5), t_max=1.0)
    schedule = torch.zeros(10, 2)
    schedule[:5, 1] = 1.0  # up for five steps, then down for five
    schedule[5:, 1] = -0.5
    data = env.rollout(10, OpenLoopPolicy(schedule, env.task.dt))
    position = data["next", "position"][0]  # [10, 2]
    # x drifts with the current; y: 5 steps at +0.1, then 5 at -0.05
    torch.testing.assert_close(position[-1], torch.tensor([1.0 + 10 * 0.1 * 0.02, 0.525]))
    torch.testing.assert_close(position[4, 1], torch.tensor(0.55))


def test_search_in_still_water_finds_the_straight_dash_and_scores_it_as_evaluation_does():
    settings = SearchSettings(population=64, elites=8, iterations=12, seed=0)
    env = make_env(n=settings.population, **STILL_WATER)
    result = cross_entropy_search(env, settings)
    # the fastest arrival: 0.45 to cover at 0.1 per time unit, t = 4.5, return ~ 5.5 + 45 * 0.02
    evaluation = evaluate_policy(make_env(n=1, **STILL_WATER), OpenLoopPolicy(result.schedule, 0.1))
    metrics = evaluation.metrics
    assert metrics["success_rate"] == 1.0
    assert metrics["arrival_time"] <= 5.5
    assert metrics["return"] == pytest.approx(result.score, abs=1e-4)
    assert result.history[-1]["elite_mean_return"] > result.history[0]["elite_mean_return"]


def test_search_refuses_an_env_of_the_wrong_size():
    with pytest.raises(ValueError, match="population"):
        cross_entropy_search(make_env(n=3, **STILL_WATER), SearchSettings(population=4, elites=2))


def test_open_loop_command_writes_metrics_schedule_and_figures_of_a_run(carried_run):
    result = run_in_process(
        "migration.open_loop", str(carried_run), "--iterations", "3", "--population", "32"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    out = carried_run / "open_loop"
    metrics = json.loads((out / "metrics.json").read_text())
    policy = json.loads((carried_run / "eval" / "metrics.json").read_text())
    test_set = {"set", "meets_bar", "paper_start", "test_phases", "validation", "selection"}
    assert set(metrics) >= set(policy) - {"checkpoint", *test_set}
    assert metrics["episodes"] == 1  # from the paper's start
    assert metrics["success_rate"] == 1.0
    saved = torch.load(out / "schedule.pt", weights_only=True)
    assert saved["schedule"].shape[-1] == 2 and saved["dt"] == pytest.approx(0.1)
    assert len((out / "search.csv").read_text().splitlines()) == 1 + 3
    assert (out / "Fig-DG_trajectory.png").stat().st_size > 10_000
    assert "open loop" in result.stdout


def test_open_loop_command_names_a_missing_run_folder(tmp_path):
    result = run_in_process("migration.open_loop", str(tmp_path / "nowhere"))
    assert result.returncode == 1
    assert "nowhere" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--seed", "-1"], "--seed"),
        (["--seed", str(2**63)], "--seed"),
        (["--seed", str(2**64)], "--seed"),
        (["--seed", "x"], "--seed"),
        (["--population", "1e11"], "--population"),
        (["--population", "100000000000"], "--population"),
        (["--population", "1"], "--population"),
        (["--iterations", "0"], "--iterations"),
        (["--iterations", "1000000"], "--iterations"),
    ],
)
def test_an_argument_out_of_range_is_refused_naming_the_option(tmp_path, argv, option):
    result = run_in_process("migration.open_loop", str(tmp_path), *argv)
    assert result.returncode == 2
    error = result.stderr.strip().splitlines()[-1]
    assert error.startswith(f"python -m migration.open_loop: error: argument {option}: ")
    assert list(tmp_path.iterdir()) == []  # refused before anything was read or written


HOLD_THE_LOCK = """
import sys
from migration.run_folder import RunFolder
with RunFolder(sys.argv[1]).writer_lock():
    print("held", flush=True)
    sys.stdin.read()
"""


def test_a_run_folder_another_process_writes_into_is_refused_before_any_work(tmp_path):
    run_dir = tmp_path / "run"
    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / ".hydra" / "config.yaml").write_text("not: read\n")  # refused before reading
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_THE_LOCK, str(run_dir)],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        result = run_in_process("migration.open_loop", str(run_dir), "--iterations", "1")
    finally:
        holder.communicate("", timeout=60)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"error: {run_dir} is in use by process {holder.pid} (a training or an evaluation "
        "writing into it); wait for it to end or stop it"
    ]
    assert not (run_dir / "open_loop").exists()


def test_a_search_beyond_memory_is_refused_naming_the_population(carried_run, monkeypatch):
    from migration import machine

    # room for the run's training (its replay buffer: 66 MB), not for 1e5 episodes of 30 steps
    monkeypatch.setattr(machine, "physical_memory_bytes", lambda: 200 * 2**20)
    before = sorted(p.name for p in carried_run.iterdir())
    result = run_in_process("migration.open_loop", str(carried_run), "--population", "100000")
    assert result.returncode == 2
    error = result.stderr.strip().splitlines()[-1]
    assert error.startswith("python -m migration.open_loop: error: argument --population: ")
    assert "a search that fits in memory" in error
    assert sorted(p.name for p in carried_run.iterdir()) == before
