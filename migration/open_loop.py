"""The open-loop reference of a training run: the best return a schedule of actions reaches.

``python -m migration.open_loop <run dir>`` searches, with the cross-entropy method and the
run's own flow and reward, for the propulsion schedule from the task's start with the highest
return (:mod:`migration.schedule_search`), starting from the actions of the run's best policy
(``--from-scratch``: from zero thrust). It writes ``<run dir>/open_loop/metrics.json`` (the keys
of ``eval/metrics.json``), ``schedule.pt``, ``search.csv`` and the double-gyre figures, and
prints them beside the policy's own evaluation. It holds the run folder's writer lock
(:meth:`RunFolder.writer_lock`) from before it reads the run until its last write: a folder a
training or an evaluation is writing into is refused at once.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from migration import build, schema, sizes
from migration.arguments import int_in, seed
from migration.atomic import save_torch_atomic, write_text_atomic
from migration.checks import ConfigError
from migration.envs import MigrationEnv
from migration.evaluate import write_evaluation
from migration.machine import physical_memory_bytes
from migration.persistence import stored_config
from migration.rollouts import evaluate_actor, evaluate_policy
from migration.run_folder import BEST, RunFolder
from migration.schedule_search import OpenLoopPolicy, SearchSettings, cross_entropy_search

MAX_POPULATION = 100_000  # candidates stepped as one batched env, as env.num_agents allows
MAX_ITERATIONS = 100_000


def open_loop_reference(
    run_dir: str | Path, settings: SearchSettings, from_scratch: bool = False, progress: bool = True
) -> dict[str, Any]:
    """Search the run's best open-loop schedule; write and return its metrics. The run folder
    is held (:meth:`RunFolder.writer_lock`) from before the run is read until the last write."""
    run = RunFolder(run_dir)
    if not run.config_yaml.is_file():  # before the lock, which would create the folder
        raise FileNotFoundError(f"{run.root} is not a training run folder: no {run.config_yaml}")
    with run.writer_lock():
        return _search_and_write(run, settings, from_scratch, progress)


class SearchTooLarge(ConfigError):
    """A population whose search would not fit in memory."""


def _search_and_write(
    run: RunFolder, settings: SearchSettings, from_scratch: bool, progress: bool
) -> dict[str, Any]:
    cfg = stored_config(run)
    need, have = search_bytes(cfg, settings.population), physical_memory_bytes()
    if need > 0.8 * have:
        raise SearchTooLarge(
            f"{str(settings.population)!r} is not allowed: a search that fits in memory: "
            f"{need / 2**30:.3g} GiB asked, {have / 2**30:.3g} GiB here for the episodes of "
            f"{run.root}"
        )
    torch.set_num_threads(cfg.train.threads)
    flow = build.make_flow(cfg.flow)
    eval_env = build.make_start_env(cfg, flow)  # one agent, released at the task's start
    task = eval_env.task
    initial = None
    if not from_scratch:
        actor = build.load_policy(cfg, eval_env, run.checkpoint(BEST))
        policy_episode = evaluate_actor(eval_env, actor).smart[0]  # as best.pt was evaluated
        initial = policy_episode["propel_velocity"] / task.propel_max  # [K', 2] in [-1, 1]
    search_env = MigrationEnv(flow, task, settings.population, device=cfg.device, seed=cfg.seed)
    bar = tqdm(total=settings.iterations, desc="open-loop search", disable=not progress)

    def report(iteration: int, record: dict[str, float]) -> None:
        bar.update(1)
        bar.set_postfix(best=f"{record['best_return']:.3f}", arrived=record["arrived"])

    result = cross_entropy_search(search_env, settings, initial=initial, progress=report)
    bar.close()

    evaluation = evaluate_policy(eval_env, OpenLoopPolicy(result.schedule, task.dt))
    out = run.open_loop_dir()
    metrics = write_evaluation(run, cfg, evaluation, out, checkpoint=None)
    save_torch_atomic(out / "schedule.pt", {"schedule": result.schedule, "dt": task.dt})
    table = io.StringIO()
    writer = csv.DictWriter(table, fieldnames=list(result.history[0]))
    writer.writeheader()
    writer.writerows(result.history)
    write_text_atomic(out / "search.csv", table.getvalue())
    return metrics


def search_bytes(cfg: schema.TrainConfig, population: int) -> int:
    """Bytes of one iteration of the search: the rollout of ``population`` schedules over an
    episode (:func:`migration.sizes.frame_bytes` a step, the steps and their stack), and the
    schedules themselves."""
    return population * sizes.episode_steps(cfg) * (2 * sizes.frame_bytes(cfg) + 4 * 2 * 4)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.open_loop", description=__doc__)
    parser.add_argument("run_dir", help="a training run folder (holds .hydra/ and checkpoints/)")
    defaults = SearchSettings()
    parser.add_argument(
        "--iterations",
        type=int_in(1, MAX_ITERATIONS),
        default=defaults.iterations,
        help=f"iterations of the search (default {defaults.iterations})",
    )
    parser.add_argument(
        "--population",
        type=int_in(2, MAX_POPULATION),
        default=defaults.population,
        help=f"candidate schedules per iteration (default {defaults.population})",
    )
    parser.add_argument(
        "--seed", type=seed, default=defaults.seed, help="the search's seed, 0..2**63 - 1"
    )
    parser.add_argument("--from-scratch", action="store_true", help="ignore the run's policy")
    args = parser.parse_args(argv)
    settings = SearchSettings(
        iterations=args.iterations,
        population=args.population,
        elites=max(2, args.population // 10),
        seed=args.seed,
    )
    try:
        metrics = open_loop_reference(args.run_dir, settings, args.from_scratch)
    except SearchTooLarge as error:
        parser.error(f"argument --population: {error}")
    except (FileNotFoundError, ValueError, RuntimeError) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    run = RunFolder(args.run_dir)
    final = run.final_checkpoint(stored_config(run).train.stop_when_solved)
    policy_metrics = run.metrics_json(run.eval_dir(final, final))
    policy = json.loads(policy_metrics.read_text()) if policy_metrics.is_file() else {}
    print(f"{'':>28s} {'open loop':>12s} {'policy':>12s}")
    for key in ("success_rate", "arrival_time", "return", "energy_ratio", "angle_correlation"):
        print(f"{key:>28s} {_fmt(metrics.get(key)):>12s} {_fmt(policy.get(key)):>12s}")
    print(f"written to {run.open_loop_dir()}")


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


if __name__ == "__main__":
    main()
