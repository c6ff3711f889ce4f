"""Our SAC beside Stable-Baselines3's on the double gyre: wall-clock and environment steps to the
first policy that meets the bar on the validation set.

``python -m migration.bench peer [--quick] [--budget SECONDS] [--seed N] [--json FILE]`` starts
two processes at the same time, each pinned to a core of its own (``os.sched_setaffinity`` in
the child: the first usable core for ours, the second for SB3's; one core for both where the
machine has one) and each with one torch thread:

- **ours**: ``python -m migration.train`` with its defaults (as ``python -m migration.bench
  train`` runs it, :mod:`migration.bench.time_to_solved`) plus ``train.threads=1`` and
  ``seed=N``; it stops at the first evaluation that meets ``solved``. Its time and agent-steps
  to the bar are those of its first solved row of ``evaluations.csv``.
- **SB3**: Stable-Baselines3's ``SAC("MlpPolicy", gymnasium.make("migration/DoubleGyre-v0"))``,
  one agent (SB3's default of one environment), with SB3's defaults (learning rate 3e-4, buffer
  of 1e6, batch 256, tau 0.005, gamma 0.99, one update per step, the entropy coefficient tuned
  to the target entropy -2) except two things that make the comparison fair: its networks are
  ours' 2 x 256 (``net_arch=[256, 256]``, which is SB3's default for SAC too, set here so that
  it stays so) and it learns after ``learning_starts=10_000`` random steps, as ours starts after
  ``train.init_random_frames=10_000``. The task is the one ours trains on
  (:func:`migration.gym_env.task_config`: the case's defaults, the exploring starts included).
  Every :data:`SB3_EVAL_EVERY` environment steps a callback scores SB3's deterministic policy
  (``model.predict(obs, deterministic=True)`` of all the validation episodes at once) on the
  validation set with our code: :func:`migration.build.make_validation_env`,
  :func:`migration.rollouts.evaluate_policy` and :func:`migration.metrics.is_solved`, as ours'
  evaluations are scored; it stops SB3 at the first that meets the bar, or at the budget.

Both sides' seconds run from launching their process (imports and setup included) to the end
of the evaluation that met the bar; their environment steps are agent-steps (ours steps 128
agents at a time, SB3 one). Before them, ours' warm-up (``time_to_solved.warm_up``, not pinned;
its seconds printed) puts its compiled update into the compile cache, as every training after
the first on a machine finds it.

Records: ``peer/{ours,sb3}/seconds_to_solved`` (limit: the budget), ``.../env_steps`` and
``.../updates`` (limit: the steps or updates of the side's last evaluation), and
``peer/ratio/seconds``, ``peer/ratio/env_steps``: ours / SB3's. A side that never meets the bar
within the budget is null, and the ratio is then a bound, computed with that side's budget (its
seconds) or its last evaluation (its steps), and its unit says so: ``ours/SB3, at most (SB3 did
not meet the bar)``, or ``at least`` where ours did not; null where neither did. ``--quick`` runs
both sides for a few thousand steps with tiny networks and a short task (the test suite's; it
need not meet the bar). The runs' folders and logs are left in a temporary folder, printed.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from migration.bench.arguments import MAX_SEED, int_in, output_file, positive_seconds
from migration.bench.results import Record, command_line, emit
from migration.bench.time_to_solved import QUICK_OVERRIDES, train_command, warm_up
from migration.logs import read_evaluations
from migration.run_folder import RunFolder

FLOW = "double_gyre"
GYM_ID = "migration/DoubleGyre-v0"
SB3_EVAL_EVERY = 1000  # environment steps between SB3's evaluations on the validation set
SB3_SETTINGS = {"net_arch": [256, 256], "learning_starts": 10_000}  # beyond SB3's defaults
# --quick: ours' tiny training (time_to_solved's), SB3 alike: a short task, tiny networks
QUICK_TASK = {"t_max": 3.0}
QUICK_SB3 = {"net_arch": [16, 16], "learning_starts": 512, "batch_size": 64}
QUICK_SB3_STEPS = 2048
QUICK_SB3_EVAL_EVERY = 1024
# what SB3's log (sb3.jsonl) keeps of each evaluation: the return and the bar's figures
LOGGED_METRICS = (
    "return",
    "success_rate",
    "arrival_time_median",
    "energy_ratio_median",
    "angle_correlation_median",
)
STOP_GRACE = 60  # seconds past the budget for SB3 to end its last evaluation by itself


def usable_cores() -> tuple[int, int]:
    """The cores of ours and SB3: the first two this process may use (the same one twice on a
    machine of one)."""
    cores = sorted(os.sched_getaffinity(0))
    return cores[0], cores[1 if len(cores) > 1 else 0]


def pinned(core: int):
    """A ``preexec_fn`` that pins the child to ``core`` before it runs anything."""

    def pin() -> None:
        os.sched_setaffinity(0, {core})

    return pin


# ------------------------------------------------------------------------------- SB3's side
def sb3_train(log: Path, seed: int, deadline: float, quick: bool) -> None:
    """SB3's SAC on the double gyre to the bar or to ``deadline`` (a unix time), one torch
    thread; a JSON line in ``log`` for each evaluation on the validation set."""
    import gymnasium
    import numpy as np
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    import migration  # noqa: F401  (registers migration/DoubleGyre-v0)
    from migration import build
    from migration.gym_env import task_config
    from migration.metrics import is_solved
    from migration.rollouts import evaluate_policy

    torch.set_num_threads(1)
    cfg = task_config(FLOW, **(QUICK_TASK if quick else {}))
    validation = build.make_validation_env(cfg, build.make_flow(cfg.flow))
    settings = {**SB3_SETTINGS, **(QUICK_SB3 if quick else {})}
    every = QUICK_SB3_EVAL_EVERY if quick else SB3_EVAL_EVERY
    model = SAC(
        "MlpPolicy",
        gymnasium.make(GYM_ID, config=cfg),
        learning_starts=settings["learning_starts"],
        batch_size=settings.get("batch_size", 256),
        policy_kwargs={"net_arch": settings["net_arch"]},
        seed=seed,
        device="cpu",
        verbose=0,
    )

    def act(tensordict):  # all the validation episodes at once, as evaluate_callable's
        observation = tensordict["observation"].cpu().numpy().copy()  # [N, D]
        action, _ = model.predict(observation, deterministic=True)
        action = np.asarray(action, dtype=np.float32).reshape(-1, 2)
        tensordict["action"] = torch.tensor(action, device=validation.device)
        return tensordict

    class Validation(BaseCallback):
        """Scores the deterministic policy every ``every`` steps; stops at the bar or the
        deadline."""

        def _on_step(self) -> bool:
            if self.num_timesteps % every:
                return time.time() < deadline
            metrics = evaluate_policy(validation, act).metrics
            solved = is_solved(metrics, cfg.solved)
            row = {
                "unix_time": time.time(),
                "env_steps": self.num_timesteps,
                "updates": int(self.model._n_updates),
                "solved": solved,
                **{key: metrics.get(key) for key in LOGGED_METRICS},
            }
            with open(log, "a") as file:
                file.write(json.dumps(row, default=float) + "\n")
            print(json.dumps(row, default=float), flush=True)
            return not solved and time.time() < deadline

    steps = QUICK_SB3_STEPS if quick else 10**12  # the full run ends at the bar or the deadline
    model.learn(total_timesteps=steps, callback=Validation())


# ---------------------------------------------------------------------------- both sides
def launch(command: list[str], core: int, log: Path) -> subprocess.Popen:
    with open(log, "wb") as out:
        return subprocess.Popen(
            command, stdout=out, stderr=subprocess.STDOUT, preexec_fn=pinned(core)
        )


def run_both(folder: Path, seed: int, budget: float, quick: bool) -> dict[str, Any]:
    """Ours and SB3's side by side, each on its core, until both end or the budget runs out."""
    ours_core, sb3_core = usable_cores()
    if ours_core == sb3_core:
        print(f"one usable core: both sides share core {ours_core}", flush=True)
    overrides = [*QUICK_OVERRIDES] if quick else ["train.threads=1"]
    run_dir = folder / "ours"
    ours_command = train_command(run_dir, "train.stop_when_solved=true", f"seed={seed}", *overrides)
    sb3_log = folder / "sb3.jsonl"
    launched = time.time()
    deadline = launched + budget
    sb3_command = [
        sys.executable,
        *("-m", "migration.bench.peer", "--sb3-log", str(sb3_log)),
        *("--seed", str(seed), "--deadline", repr(deadline), *(["--quick"] if quick else [])),
    ]
    print(f"ours on core {ours_core}:", " ".join(ours_command), flush=True)
    print(f"SB3 on core {sb3_core}:", " ".join(sb3_command), flush=True)
    processes = {
        "ours": launch(ours_command, ours_core, folder / "ours.log"),
        "sb3": launch(sb3_command, sb3_core, folder / "sb3.log"),
    }
    try:
        for name, process in processes.items():
            ends = deadline + (STOP_GRACE if name == "sb3" else 0)
            try:
                process.wait(timeout=max(ends - time.time(), 0))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
                print(f"{name}: stopped after the budget of {budget:.0f} s", flush=True)
                continue
            if process.returncode:
                tail = (folder / f"{name}.log").read_text(errors="replace")[-3000:]
                raise RuntimeError(f"{name} failed ({process.returncode}):\n{tail}")
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
                process.wait()
    ours_rows = [
        {**row, "env_steps": row["frames"]}
        for row in read_evaluations(RunFolder(run_dir).evaluations_csv)
    ]
    sb3_rows = (
        [json.loads(line) for line in sb3_log.read_text().splitlines()] if sb3_log.exists() else []
    )
    return {"ours": side(ours_rows, launched), "sb3": side(sb3_rows, launched)}


def side(rows: list[dict[str, Any]], launched: float) -> dict[str, Any]:
    """A side's first solved evaluation (NaN where none) and its last one's steps, updates."""
    solved = next((row for row in rows if row["solved"]), None)
    last = rows[-1] if rows else {}

    def at_solved(key: str) -> float:
        return math.nan if solved is None else float(solved[key])

    return {
        "solved": solved is not None,
        "seconds": math.nan if solved is None else solved["unix_time"] - launched,
        "env_steps": at_solved("env_steps"),
        "updates": at_solved("updates"),
        "last_env_steps": float(last.get("env_steps", math.nan)),
        "last_updates": float(last.get("updates", math.nan)),
    }


def ratio(ours: float, sb3: float, ours_bound: float, sb3_bound: float) -> tuple[float, str]:
    """ours / SB3's, or the bound a side that never met the bar (NaN) leaves, and its unit."""
    if math.isnan(ours) and math.isnan(sb3):
        return math.nan, "ours/SB3 (neither met the bar)"
    if math.isnan(sb3):
        return ours / sb3_bound, "ours/SB3, at most (SB3 did not meet the bar)"
    if math.isnan(ours):
        return ours_bound / sb3, "ours/SB3, at least (ours did not meet the bar)"
    return ours / sb3, "ours/SB3"


def peer_records(results: dict[str, Any], budget: float) -> list[Record]:
    records = []
    for name in ("ours", "sb3"):
        result = results[name]
        records += [
            Record(f"peer/{name}/seconds_to_solved", result["seconds"], "s", budget),
            Record(
                f"peer/{name}/env_steps", result["env_steps"], "agent-steps",
                result["last_env_steps"],
            ),
            Record(f"peer/{name}/updates", result["updates"], "updates", result["last_updates"]),
        ]  # fmt: skip
    ours, sb3 = results["ours"], results["sb3"]
    seconds = ratio(ours["seconds"], sb3["seconds"], budget, budget)
    steps = ratio(
        ours["env_steps"], sb3["env_steps"], ours["last_env_steps"], sb3["last_env_steps"]
    )
    records += [Record("peer/ratio/seconds", *seconds), Record("peer/ratio/env_steps", *steps)]
    return records


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench peer", description=__doc__)
    parser.add_argument("--json", type=output_file, help="write the records to this file")
    parser.add_argument("--seed", type=int_in(0, MAX_SEED), default=0, help="of both (default 0)")
    parser.add_argument(
        "--budget", type=positive_seconds, default=1800, help="stop a side after s (default 1800)"
    )
    parser.add_argument("--quick", action="store_true", help="a tiny run of both sides")
    # the SB3 side's own process, started by the suite
    parser.add_argument("--sb3-log", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--deadline", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.sb3_log is not None:
        sb3_train(args.sb3_log, args.seed, args.deadline, args.quick)
        return
    if importlib.util.find_spec("stable_baselines3") is None:
        parser.error("needs Stable-Baselines3: pip install 'migration[peers]'")
    if not args.quick:  # --quick: an eager update, nothing to compile
        print(f"warm-up: {warm_up(['train.threads=1'], args.budget):.1f} s", flush=True)
    folder = Path(tempfile.mkdtemp(prefix=f"bench-peer-seed{args.seed}-"))
    results = run_both(folder, args.seed, args.budget, args.quick)
    for name in ("ours", "sb3"):
        state = "met the bar" if results[name]["solved"] else "never met the bar"
        print(f"{name} {state} ({folder})", flush=True)
    records = peer_records(results, args.budget)
    print()
    emit(records, args.json, command_line("peer", argv))


if __name__ == "__main__":
    main()
