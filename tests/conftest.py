import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from migration.bench.time_to_solved import TINY_TRAINING

ROOT = Path(__file__).resolve().parents[1]


def pytest_configure(config):
    """One torch thread in each worker and in each process a test starts: the two workers
    share the two cores, and a second OpenMP thread per worker would oversubscribe them (each
    parallel region then waits for a thread the other worker's process holds)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)


# A training run small enough for the suite: short episodes, tiny networks, a few updates.
TINY_TRAIN = [*TINY_TRAINING, "train.total_frames=3072"]


def run_module(module: str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``python -m module args`` from the repository root, as a user would."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}  # OMP_NUM_THREADS=1: pytest_configure
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def evaluation_columns(run_dir: Path, *keys: str) -> list[dict[str, str]]:
    """The ``keys`` of each row of a run's ``evaluations.csv``, as written (so "nan" equals
    "nan", where an episode has no spread of angles)."""
    with open(run_dir / "evaluations.csv", newline="") as file:
        return [{key: row[key] for key in keys} for row in csv.DictReader(file)]


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """A finished tiny training run through the real Hydra entry point."""
    run_dir = tmp_path_factory.mktemp("train") / "run"
    result = run_module("migration.train", *TINY_TRAIN, f"hydra.run.dir={run_dir}")
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


@pytest.fixture(scope="session")
def carried_run(tmp_path_factory) -> Path:
    """A tiny run whose goal lies on the path the current carries every agent along.

    Propulsion is 1e-4 against a current of about 0.2, so every policy arrives; with a loose bar
    the first evaluation meets it and training stops there (``train.stop_when_solved``).
    """
    import torch

    from migration.flows.double_gyre import DoubleGyre

    flow, position, dt = DoubleGyre(), torch.tensor([[0.2, 0.8]]), 0.1
    for k in range(5):
        position = position + dt * flow.velocity(position, torch.tensor([k * dt]))
    goal = [round(float(v), 4) for v in position[0]]
    run_dir = tmp_path_factory.mktemp("carried") / "run"
    result = run_module(
        "migration.train",
        *TINY_TRAIN,
        "env.start=[0.2,0.8]",
        f"env.goal=[{goal[0]},{goal[1]}]",
        "env.propel_max=1e-4",
        "solved.max_energy_ratio=100",
        "solved.min_angle_correlation=-1",
        "train.stop_when_solved=true",
        f"hydra.run.dir={run_dir}",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir
