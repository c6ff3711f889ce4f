"""``python -m migration.bench env [--json FILE] [--quick]``: agent-steps/s of the environment.

For each number of agents N, one run measures in interleaved rounds (so that a neighbour's
burst on a shared machine slows all three alike; each figure the median over the rounds):

* ``env/raw_kernel/N=<n>``: the step's arithmetic alone in plain torch on ``[N, ...]`` tensors
  (:meth:`MigrationEnv.advance_state`: flow velocity, kinematics, energies, reward, outcome,
  observation), with the release of agents that ended (``torch.where`` on a fresh release of
  all N, after a step where any ended), no tensordict, no specs: the ceiling of the two below;
* ``env/rollout/N=<n>``: ``env.rollout(T, break_when_any_done=False)`` with uniformly random
  actions, as TorchRL steps and partially resets the batched environment;
* ``env/collector/N=<n>``: the training loop's ``Collector`` over the same environment with
  uniformly random actions (its ``init_random_frames`` phase), batches of ``N x T`` frames.

The double gyre with the training task (exploring starts over the domain and in time), one
thread unless ``--threads``. Both TorchRL figures have the raw kernel's rate as their limit.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torchrl.collectors import Collector

from migration.bench.arguments import ints_in, output_file, positive_int, thread_count
from migration.bench.results import Record, command_line, emit
from migration.envs import MigrationEnv, TaskParams
from migration.flows.double_gyre import DoubleGyre

# The training task of the default config (conf: env), which the environment's defaults are not.
TRAINING_TASK = TaskParams(random_start_fraction=0.75, random_start_time=0.5, time_bonus=2.0)


def make_env(num_agents: int) -> MigrationEnv:
    return MigrationEnv(DoubleGyre(), TRAINING_TASK, num_agents, seed=0)


def steps_per_round(num_agents: int) -> int:
    """Batched steps T of one timing: about 2**17 agent-steps, at least 10, at most 500."""
    return min(500, max(10, 2**17 // num_agents))


def raw_kernel(env: MigrationEnv, steps: int) -> Callable[[], None]:
    """``steps`` steps of the raw kernel from a fresh release, random actions."""
    generator = torch.Generator().manual_seed(1)

    def run() -> None:
        state = env.release_state()
        for _ in range(steps):
            action = torch.rand(env.num_agents, 2, generator=generator) * 2 - 1  # [N, 2]
            state = env.advance_state(state, action)
            done = state["done"]  # [N, 1]
            if done.any():  # as the environment, release only when some agent ended
                fresh = env.release_state()
                state = {key: torch.where(done, fresh[key], state[key]) for key in fresh}

    return run


def rollout(env: MigrationEnv, steps: int) -> Callable[[], None]:
    def run() -> None:
        env.rollout(steps, break_when_any_done=False)

    return run


def collector(env: MigrationEnv, steps: int) -> Callable[[], None]:
    """One batch of ``N x steps`` frames per call of the training loop's collector."""
    frames = env.num_agents * steps
    batches = iter(
        Collector(
            env,
            None,  # uniformly random actions from the action spec
            frames_per_batch=frames,
            total_frames=-1,
            device=env.device,
            auto_register_policy_transforms=False,
        )
    )

    def run() -> None:
        next(batches)

    return run


def measure(num_agents: int, rounds: int, steps: int | None = None) -> list[Record]:
    steps = steps or steps_per_round(num_agents)
    runs = {
        "raw_kernel": raw_kernel(make_env(num_agents), steps),
        "rollout": rollout(make_env(num_agents), steps),
        "collector": collector(make_env(num_agents), steps),
    }
    for run in runs.values():  # warm up
        run()
    seconds: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            seconds[name].append(time.perf_counter() - start)
    rate = {name: num_agents * steps / statistics.median(s) for name, s in seconds.items()}
    unit = "agent-steps/s"
    return [
        Record(f"env/raw_kernel/N={num_agents}", rate["raw_kernel"], unit),
        Record(f"env/rollout/N={num_agents}", rate["rollout"], unit, rate["raw_kernel"]),
        Record(f"env/collector/N={num_agents}", rate["collector"], unit, rate["raw_kernel"]),
    ]


QUICK = {"agents": "1,64", "rounds": 3}  # --quick, where the option is not given
DEFAULTS = {"agents": "1,64,1024,4096,16384", "rounds": 7}
MAX_AGENTS = 100_000  # as env.num_agents allows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench env", description=__doc__)
    parser.add_argument("--json", type=output_file, help="write the records to this file")
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"a few steps, and where not given --agents {QUICK['agents']} --rounds "
        f"{QUICK['rounds']}",
    )
    parser.add_argument(
        "--agents",
        type=ints_in(1, MAX_AGENTS),
        help=f"numbers of agents N (default {DEFAULTS['agents']})",
    )
    parser.add_argument(
        "--rounds",
        type=positive_int,
        help=f"interleaved rounds per figure (default {DEFAULTS['rounds']})",
    )
    parser.add_argument("--threads", type=thread_count, default=1, help="torch intra-op threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    preset = QUICK if args.quick else DEFAULTS  # an option given on the command line wins
    agents = [int(n) for n in (args.agents or preset["agents"]).split(",")]
    rounds = args.rounds or preset["rounds"]
    steps = 10 if args.quick else None
    records = []
    for num_agents in agents:
        records += measure(num_agents, rounds, steps)
        for record in records[-3:]:
            print(record, flush=True)
    print()
    emit(records, args.json, command_line("env", argv))


if __name__ == "__main__":
    main()
