import contextlib
import csv
import io
import logging
import os
import runpy
import shutil
import signal
import subprocess
import sys
import tempfile
import traceback
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from filelock import FileLock

from migration.bench.time_to_solved import TINY_TRAINING
from migration.flows import Flow

ROOT = Path(__file__).resolve().parents[1]


def pytest_configure(config):
    """One torch thread in each worker and in each process a test starts: the two workers
    share the two cores, and a second OpenMP thread per worker would oversubscribe them (each
    parallel region then waits for a thread the other worker's process holds)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    # compiled updates are traced anew in each run of the suite, not loaded from the user's
    # cache (migration.agents.compile_cache), into a folder removed at the end
    os.environ["MIGRATION_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="migration-compile-cache-")


def pytest_unconfigure(config):
    cache = os.environ.pop("MIGRATION_COMPILE_CACHE", None)
    if cache:
        shutil.rmtree(cache, ignore_errors=True)


# A training run small enough for the suite: short episodes, tiny networks, a few updates.
TINY_TRAIN = [*TINY_TRAINING, "train.total_frames=3072"]


@contextlib.contextmanager
def process_state_kept() -> Iterator[None]:
    """Puts back what a command may change in the process that runs it: ``sys.argv``, the
    working folder (Hydra's ``version_base=None`` apps change into their run folder), the
    environment (Hydra's ``env_set``), torch's threads and the root logger's handlers."""
    argv, cwd, environ, threads = sys.argv, os.getcwd(), dict(os.environ), torch.get_num_threads()
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        yield
    finally:
        sys.argv = argv
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(environ)
        torch.set_num_threads(threads)
        for handler in root.handlers:
            if handler not in handlers:
                handler.close()
        root.handlers[:] = handlers
        root.setLevel(level)


class Expired(BaseException):
    """The alarm of :func:`run_in_process`: not an ``Exception``, so that no ``except Exception``
    of the command (Hydra reports those as exit status 1) can take it for the command's error."""


def run_in_process(module: str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the command ``python -m module args`` in this process: the module run as
    ``__main__`` with ``sys.argv`` set, as the interpreter runs it, its output captured and the
    exit status of its ``SystemExit`` (or 1 and the traceback on stderr, as an interpreter would
    give). The same entry point as the user's command without a new interpreter's seconds of
    imports; past ``timeout`` seconds it raises ``subprocess.TimeoutExpired``, as
    ``subprocess.run`` would. What needs a process of its own (a signal, a kill, a second
    process beside it) starts one with ``subprocess``."""
    command = [module, *args]

    def expire(signum, frame):
        raise Expired

    out, err, code = io.StringIO(), io.StringIO(), 0
    with process_state_kept(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        sys.argv = command
        alarm = signal.signal(signal.SIGALRM, expire)
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            with warnings.catch_warnings():  # "found in sys.modules": run afresh, as intended
                warnings.simplefilter("ignore", RuntimeWarning)
                runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as exit:  # sys.exit(code), sys.exit() or sys.exit("message")
            code = exit.code if isinstance(exit.code, int) else int(exit.code is not None)
            if isinstance(exit.code, str):
                print(exit.code, file=sys.stderr)
        except Expired:
            raise subprocess.TimeoutExpired(command, timeout) from None
        except Exception:
            traceback.print_exc()
            code = 1
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, alarm)
    return subprocess.CompletedProcess(command, code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def shared_folder(tmp_path_factory, worker_id) -> Path:
    """A folder all xdist workers of this run share (the run's own base folder without xdist)."""
    base = tmp_path_factory.getbasetemp()
    return base if worker_id == "master" else base.parent


@pytest.fixture(scope="session")
def tiny_recordings(shared_folder) -> Path:
    """A recording cache folder holding the tiny Rayleigh-Benard recordings of flow seeds 0
    (training, validation) and 1 (test) (``TINY_RECORDING``), made once in the suite by
    ``python -m migration.record`` and shared by the workers."""
    from tests.cases.test_rayleigh_benard_case import TINY_RECORDING

    folder = shared_folder / "tiny-recordings"
    with FileLock(shared_folder / "tiny-recordings.lock"):
        if not (folder / "made").exists():
            for seed in (0, 1):
                result = run_in_process(
                    "migration.record",
                    *TINY_RECORDING,
                    f"flow.seed={seed}",
                    f"flow.cache_dir={folder}",
                    "progress=false",
                    f"hydra.run.dir={shared_folder / f'tiny-recording-{seed}'}",
                )
                assert result.returncode == 0, result.stderr[-3000:]
            (folder / "made").touch()
    return folder


def evaluation_columns(run_dir: Path, *keys: str) -> list[dict[str, str]]:
    """The ``keys`` of each row of a run's ``evaluations.csv``, as written (so "nan" equals
    "nan", where an episode has no spread of angles)."""
    with open(run_dir / "evaluations.csv", newline="") as file:
        return [{key: row[key] for key in keys} for row in csv.DictReader(file)]


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """A finished tiny training run through the real Hydra entry point."""
    run_dir = tmp_path_factory.mktemp("train") / "run"
    result = run_in_process("migration.train", *TINY_TRAIN, f"hydra.run.dir={run_dir}")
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
    result = run_in_process(
        "migration.train",
        *TINY_TRAIN,
        "env.start=[0.2,0.8]",
        f"env.goal=[{goal[0]},{goal[1]}]",
        "env.propel_max=1e-4",
        "eval.start_square=0.01",  # starts the current carries within delta_0 of the goal
        "solved.max_energy_ratio=100",
        "solved.min_angle_correlation=-1",
        "train.stop_when_solved=true",
        f"hydra.run.dir={run_dir}",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


class ReadLog(Flow):
    """A flow that passes every read to ``flow`` and logs it as ``(phase[0], positions [N, 2],
    flow times [N])`` into ``reads``: what a run read of which flow, and when."""

    def __init__(self, flow: Flow, reads: list, phase: list[str]):
        super().__init__()
        self.flow, self.reads, self.phase = flow, reads, phase
        self.length, self.height = flow.length, flow.height

    @property
    def period(self) -> float | None:
        return self.flow.period

    @property
    def max_speed(self) -> float:
        return self.flow.max_speed

    def velocity(self, pos: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        self.reads.append((self.phase[0], pos.detach().clone(), t.detach().clone()))
        return self.flow.velocity(pos, t)

    def temperature(self, pos: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.flow.temperature(pos, t)

    def advance(self, dt: float) -> None:
        self.flow.advance(dt)

    def inside(self, pos: torch.Tensor) -> torch.Tensor:
        return self.flow.inside(pos)

    def __getattr__(self, name: str):  # what else a figure asks of the flow
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.flow, name)


@contextlib.contextmanager
def reads_logged(monkeypatch_context) -> Iterator[list]:
    """Every flow a run builds (:func:`migration.build.make_flow`) as a :class:`ReadLog`, its
    reads tagged ``"training"`` until the final evaluation (:func:`evaluate_run`) starts, then
    ``"final"``; yields ``[(flow config, phase, positions, times), ...]``."""
    from migration import build, evaluate

    log: list = []
    phase = ["training"]
    make_flow, evaluate_run = build.make_flow, evaluate.evaluate_run

    def logged_flow(flow_cfg):
        reads: list = []
        log.append((flow_cfg, reads))
        return ReadLog(make_flow(flow_cfg), reads, phase)

    def final_evaluation(*args, **kwargs):
        phase[0] = "final"
        return evaluate_run(*args, **kwargs)

    monkeypatch_context.setattr(build, "make_flow", logged_flow)
    monkeypatch_context.setattr(evaluate, "evaluate_run", final_evaluation)
    yield log
