"""Train a SAC agent to migrate through a flow: ``python -m migration.train [overrides]``.

The loop reads top to bottom: collect a batch from N agents, store it, take gradient steps,
and every so often evaluate the deterministic policy from the task's start (the best evaluation
return is kept as ``checkpoints/best.pt``, the paper's "best model") and write a checkpoint.
At the end the best policy is evaluated against the naive agent into ``eval/``.

SIGINT or SIGTERM finishes the current batch of updates, writes a checkpoint and exits;
``python -m migration.train resume=<run dir>`` continues exactly where the checkpoint left off.
"""

from __future__ import annotations

import csv
import io
import math
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.postprocs import MultiStep
from torchrl.record.loggers.tensorboard import TensorboardLogger
from tqdm import tqdm

from migration import schema
from migration.agents.sac import (
    learning_rate,
    make_loss,
    make_optimizers,
    sac_update,
    set_learning_rate,
)
from migration.atomic import write_text_atomic
from migration.checkpoint import (
    CheckpointError,
    load_buffer,
    load_checkpoint,
    prune,
    save_buffer,
    save_checkpoint,
)
from migration.checks import ConfigError
from migration.envs import ARRIVED, OUTCOME_NAMES, MigrationEnv
from migration.evaluate import evaluate_policy, evaluate_run, is_solved, make_eval_env
from migration.flows import make_flow
from migration.runs import load_config, make_agent, task_params

# What the SAC loss reads from a transition; the rest of the tensordict is not stored.
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)
EPISODE_COLUMNS = ("frame", "return", "outcome", "arrival_time", "E_propel", "released_at_start")
EVALUATION_COLUMNS = (
    "frames",
    "updates",
    "wall_time",
    "unix_time",
    "return",
    "success_rate",
    "arrival_time",
    "energy_ratio",
    "angle_correlation",
    "solved",
)
# Overrides a resumed run accepts; anything else would change what the checkpoint trained.
RESUME_OVERRIDES = ("resume", "train.total_frames", "train.threads", "debug")

schema.register()


class TrainingError(RuntimeError):
    """Training cannot go on (a non-finite loss, a checkpoint that does not fit)."""


@dataclass
class Progress:
    """Counters of a training run; saved in every checkpoint."""

    frames: int = 0  # environment frames collected (agent steps)
    updates: int = 0  # gradient updates taken
    updates_owed: float = 0.0  # fractional updates carried to the next batch
    best_return: float = -math.inf  # best evaluation return so far (best.pt)
    first_solved: int | None = None  # frames at the first evaluation that met `solved` (solved.pt)
    last_eval: int = 0  # frames at the last evaluation
    last_checkpoint: int = 0  # frames at the last checkpoint


class EpisodeLog:
    """Rows of finished training episodes, kept in memory and written atomically as CSV."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[tuple] = []

    def add(self, batch: TensorDictBase, frames_before: int) -> list[tuple]:
        """Append a row per episode that ended in ``batch`` ``[N, T]``; return the new rows."""
        nxt = batch["next"]
        agent, step = nxt["done"].squeeze(-1).nonzero(as_tuple=True)
        ended = nxt[agent, step]
        frames = frames_before + (step + 1) * batch.shape[0]
        outcome = ended["outcome"].squeeze(-1)
        arrival = torch.where(outcome == ARRIVED, ended["time"].squeeze(-1), torch.nan)
        new = sorted(
            zip(
                frames.tolist(),
                ended["episode_return"].squeeze(-1).tolist(),
                [OUTCOME_NAMES[o] for o in outcome.tolist()],
                arrival.tolist(),
                ended["E_propel"].squeeze(-1).tolist(),
                [int(s) for s in ended["released_at_start"].squeeze(-1).tolist()],
                strict=True,
            ),
            key=lambda row: row[0],
        )
        self.rows.extend(new)
        return new

    def load(self, up_to_frame: int) -> None:
        """Read back the rows of a run being resumed, up to its checkpoint."""
        with open(self.path, newline="") as file:
            for r in csv.DictReader(file):
                if int(r["frame"]) <= up_to_frame:
                    arrival = float(r["arrival_time"]) if r["arrival_time"] else math.nan
                    self.rows.append(
                        (int(r["frame"]), float(r["return"]), r["outcome"], arrival,
                         float(r["E_propel"]), int(r["released_at_start"]))
                    )  # fmt: skip

    def write(self) -> None:
        text = io.StringIO()
        writer = csv.writer(text)
        writer.writerow(EPISODE_COLUMNS)
        for frame, ret, outcome, arrival, energy, at_start in self.rows:
            arrival_text = "" if math.isnan(arrival) else repr(arrival)
            writer.writerow([frame, repr(ret), outcome, arrival_text, repr(energy), at_start])
        write_text_atomic(self.path, text.getvalue())


class EvaluationLog:
    """``evaluations.csv``: one row per periodic evaluation, rewritten atomically."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[str] = []

    def add(self, metrics: dict[str, Any]) -> None:
        self.rows.append(
            ",".join("" if metrics[k] is None else str(metrics[k]) for k in EVALUATION_COLUMNS)
        )
        write_text_atomic(self.path, "\n".join([",".join(EVALUATION_COLUMNS), *self.rows]) + "\n")

    def load(self, up_to_frame: int) -> None:
        lines = self.path.read_text().splitlines()[1:] if self.path.exists() else []
        self.rows = [line for line in lines if int(line.split(",")[0]) <= up_to_frame]


class ScalarLog:
    """TensorBoard scalars held back until the next checkpoint, so that a resumed run neither
    repeats nor misses a step."""

    def __init__(self, logger: TensorboardLogger):
        self.logger = logger
        self.pending: list[tuple[str, float, int]] = []

    def add(self, name: str, value: float, step: int) -> None:
        self.pending.append((name, float(value), int(step)))

    def flush(self) -> None:
        for name, value, step in self.pending:
            self.logger.log_scalar(name, value, step=step)
        self.logger.experiment.flush()
        self.pending.clear()


class Interrupt:
    """Turns SIGINT and SIGTERM into a request to stop at the next safe point."""

    def __init__(self):
        self.signum: int | None = None

    def __enter__(self) -> Interrupt:
        self._previous = {
            s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)
        }
        return self

    def _handle(self, signum, frame) -> None:
        self.signum = signum

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def make_replay_buffer(cfg: schema.SACConfig, device: str) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.buffer_size, device=device), batch_size=cfg.batch_size
    )


def train(cfg: schema.TrainConfig, run_dir: Path, resume: bool = False) -> dict[str, Any] | None:
    """Train per ``cfg`` into ``run_dir`` (continuing its checkpoint if ``resume``).

    Returns the final evaluation's metrics, or None when a signal stopped the run early.
    """
    torch.set_num_threads(cfg.train.threads)
    torch.manual_seed(cfg.seed)
    flow = make_flow(cfg.flow)
    env = MigrationEnv(
        flow, task_params(cfg.env), cfg.env.num_agents, device=cfg.device, seed=cfg.seed
    )
    actor, qvalue = make_agent(cfg, env)
    loss, target_updater = make_loss(actor, qvalue, cfg.agent)
    optimizers = make_optimizers(loss, cfg.agent.lr)
    buffer = make_replay_buffer(cfg.agent, cfg.device)
    # n-step targets: MultiStep rewrites "next" n steps ahead and sets steps_to_next_obs,
    # which SACLoss's TD(0) estimator reads as gamma ** steps_to_next_obs.
    multistep = MultiStep(cfg.agent.gamma, cfg.agent.n_steps) if cfg.agent.n_steps > 1 else None
    eval_env = make_eval_env(cfg, flow)
    episodes = EpisodeLog(run_dir / "episodes.csv")
    evaluations = EvaluationLog(run_dir / "evaluations.csv")
    checkpoints = run_dir / "checkpoints"
    progress, state = Progress(), None
    if resume:
        state = load_checkpoint(checkpoints / "last.pt")
        restore(state, actor, loss, optimizers, env, buffer, checkpoints)
        progress = Progress(**state["progress"])
        episodes.load(progress.frames)
        evaluations.load(progress.frames)
    scalars = ScalarLog(TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir)))

    def checkpoint() -> None:
        check_finite(loss, progress)
        buffer_dir = f"buffer-{progress.frames}"
        saved_buffer = save_buffer(buffer, checkpoints / buffer_dir)
        episodes.write()
        scalars.flush()
        save_checkpoint(
            checkpoints / "last.pt",
            {
                "actor": actor.state_dict(),
                "loss": loss.state_dict(),
                "optimizers": {k: opt.state_dict() for k, opt in optimizers.items()},
                "progress": asdict(progress),
                "rng": {"torch": torch.get_rng_state(), "env": env.generator.get_state()},
                "env_state": env.running_state().to_dict(),
                "buffer": {"dir": buffer_dir, **saved_buffer},
                "observation_size": env.observation_size,
                "config": OmegaConf.to_container(OmegaConf.structured(cfg)),
            },
        )
        prune(checkpoints, "buffer-*", keep=buffer_dir)
        progress.last_checkpoint = progress.frames

    batch_frames = cfg.env.num_agents * cfg.train.steps_per_batch
    remaining = cfg.train.total_frames - progress.frames
    collector = Collector(
        env,
        actor,
        frames_per_batch=batch_frames,
        total_frames=whole_batches(max(remaining, 1), batch_frames),
        init_random_frames=whole_batches(
            max(cfg.train.init_random_frames - progress.frames, 0), batch_frames
        ),
        device=cfg.device,
        auto_register_policy_transforms=False,
    )
    if state is not None:  # after the collector, whose construction draws random numbers
        torch.set_rng_state(state["rng"]["torch"])
    start_time = time.perf_counter()
    bar = tqdm(
        total=cfg.train.total_frames, initial=progress.frames, unit="frame", dynamic_ncols=True
    )
    with Interrupt() as interrupt:
        for batch in collector if remaining > 0 else []:
            frames_before = progress.frames
            progress.frames += batch.numel()
            transitions = batch.select(*TRANSITION_KEYS)
            if multistep is not None:
                transitions = multistep(transitions).exclude("gamma", "nonterminal")
            buffer.extend(transitions.reshape(-1))
            for frame, ret, outcome, _, energy, _ in episodes.add(batch, frames_before):
                scalars.add("episode/return", ret, frame)
                scalars.add("episode/success", outcome == "arrived", frame)
                scalars.add("episode/E_propel", energy, frame)

            if progress.frames >= cfg.train.init_random_frames:
                progress.updates_owed += batch.numel() * cfg.agent.updates_per_frame
                fraction = progress.frames / cfg.train.total_frames
                lr = learning_rate(cfg.agent.lr, cfg.agent.lr_final, fraction)
                set_learning_rate(optimizers, lr)  # from progress alone, so resuming keeps it
                for _ in range(int(progress.updates_owed)):
                    losses = sac_update(loss, optimizers, buffer.sample())
                    target_updater.step()
                    progress.updates += 1
                if int(progress.updates_owed):
                    if not all(torch.isfinite(v).all() for v in losses.values()):
                        raise TrainingError(non_finite_message(progress, checkpoints))
                    for key, value in losses.items():
                        scalars.add(f"train/{key}", value, progress.frames)
                    scalars.add("train/lr", lr, progress.frames)
                progress.updates_owed -= int(progress.updates_owed)

            solved = False
            last = progress.frames >= cfg.train.total_frames
            if progress.frames - progress.last_eval >= cfg.train.eval_every_frames or last:
                progress.last_eval = progress.frames
                metrics, _, _ = evaluate_policy(eval_env, actor, asdict(cfg.flow))
                metrics.update(frames=progress.frames, updates=progress.updates)
                metrics["wall_time"] = time.perf_counter() - start_time  # s since this start
                metrics["unix_time"] = time.time()
                solved = metrics["solved"] = is_solved(metrics, cfg.solved)
                for key in ("return", "success_rate", "energy_ratio", "angle_correlation"):
                    if metrics[key] is not None:
                        scalars.add(f"eval/{key}", metrics[key], progress.frames)
                if metrics["return"] > progress.best_return:
                    progress.best_return = metrics["return"]
                    save_checkpoint(
                        checkpoints / "best.pt", {"actor": actor.state_dict(), "metrics": metrics}
                    )
                if solved and progress.first_solved is None:
                    progress.first_solved = progress.frames
                    save_checkpoint(
                        checkpoints / "solved.pt", {"actor": actor.state_dict(), "metrics": metrics}
                    )
                evaluations.add(metrics)
                bar.set_postfix(
                    eval_return=f"{metrics['return']:.2f}",
                    best=f"{progress.best_return:.2f}",
                    arrived=metrics["success_rate"] == 1.0,
                )
            bar.update(batch.numel())
            stop = solved and cfg.train.stop_when_solved
            due = progress.frames - progress.last_checkpoint >= cfg.train.checkpoint_every_frames
            if due or last or stop or interrupt.signum is not None:
                checkpoint()
            if interrupt.signum is not None:
                bar.close()
                collector.shutdown()
                name = signal.Signals(interrupt.signum).name
                print(
                    f"{name}: stopped after {progress.frames} frames; checkpoint written.\n"
                    f"resume with: python -m migration.train resume={run_dir}",
                    file=sys.stderr,
                )
                return None
            if stop:
                break
    bar.close()
    collector.shutdown()
    if progress.last_checkpoint != progress.frames:
        checkpoint()
    return evaluate_run(run_dir, final_checkpoint(cfg, progress))


def final_checkpoint(cfg: schema.TrainConfig, progress: Progress) -> str:
    """The policy the end of training evaluates: the first to meet the bar when training stops
    there (``train.stop_when_solved``), else the best evaluation return (the paper's choice)."""
    solved = progress.first_solved is not None
    return "solved.pt" if cfg.train.stop_when_solved and solved else "best.pt"


def whole_batches(frames: int, batch_frames: int) -> int:
    """``frames`` rounded up to whole collector batches (the collector rounds so, too)."""
    return -(-frames // batch_frames) * batch_frames


def restore(state, actor, loss, optimizers, env, buffer, checkpoints: Path) -> None:
    """Put a checkpoint's networks, optimisers, agents, env RNG and replay buffer back."""
    if state["observation_size"] != env.observation_size:
        raise CheckpointError(
            f"the checkpoint's observation has {state['observation_size']} entries, "
            f"this configuration's {env.observation_size}"
        )
    actor.load_state_dict(state["actor"])
    loss.load_state_dict(state["loss"])
    for key, opt in optimizers.items():
        opt.load_state_dict(state["optimizers"][key])
    env.generator.set_state(state["rng"]["env"])
    env.restore(TensorDict(state["env_state"], batch_size=env.batch_size))
    load_buffer(buffer, checkpoints / state["buffer"]["dir"], state["buffer"])


def check_finite(loss, progress: Progress) -> None:
    for name, param in loss.named_parameters():
        if not torch.isfinite(param).all():
            raise TrainingError(f"parameter {name} is not finite at frame {progress.frames}")


def non_finite_message(progress: Progress, checkpoints: Path) -> str:
    return (
        f"a SAC loss became NaN or infinite at update {progress.updates} "
        f"(frame {progress.frames}); the last good checkpoint is kept in {checkpoints}. "
        "Try a lower agent.lr or another seed."
    )


def resumed_config(config: schema.TrainConfig) -> schema.TrainConfig:
    """The stored config of the run named by ``resume``, with the overrides a resume accepts."""
    run_dir = Path(config.resume)
    has_checkpoint = (run_dir / "checkpoints" / "last.pt").is_file()
    schema.require(
        has_checkpoint, "resume", str(run_dir), "a training run folder with a checkpoint"
    )
    overridden = [o.split("=", 1)[0].lstrip("+~") for o in HydraConfig.get().overrides.task]
    for key in overridden:
        schema.require(
            key in RESUME_OVERRIDES or key.startswith("hydra."),
            key,
            "(overridden)",
            f"a resumed run keeps its config; only {RESUME_OVERRIDES}",
        )
    stored = load_config(run_dir)
    stored.resume = config.resume
    stored.debug = config.debug
    for key in ("total_frames", "threads"):
        if f"train.{key}" in overridden:
            setattr(stored.train, key, getattr(config.train, key))
    return stored


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> dict[str, Any] | None:
    config: schema.TrainConfig = OmegaConf.to_object(cfg)
    try:
        if config.resume:
            config = resumed_config(config)
        schema.validate(config)
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        metrics = train(config, run_dir, resume=bool(config.resume))
    except (ConfigError, CheckpointError, TrainingError, FileNotFoundError) as error:
        if config.debug:
            raise
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    if metrics is None:  # stopped by a signal, checkpoint written
        sys.exit(0)
    summary = ", ".join(
        f"{k}={metrics[k]:.3g}" if isinstance(metrics[k], float) else f"{k}={metrics[k]}"
        for k in ("success_rate", "arrival_time", "return", "energy_ratio", "angle_correlation")
    )
    print(f"evaluation of {metrics['checkpoint']}: {summary}\nrun folder: {run_dir}")
    return metrics


if __name__ == "__main__":
    main()
