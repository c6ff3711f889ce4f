"""Train a SAC agent to migrate through a flow: ``python -m migration.train [overrides]``.

The loop reads top to bottom: collect a batch from N agents, store it, take gradient steps,
and every so often evaluate the deterministic policy from the task's start, with its snapshots
taken since the evaluation before (``train.eval_snapshot_every``; the best evaluation return is
kept as ``checkpoints/best.pt``, the paper's "best model"; the first policy evaluated that
meets the ``solved`` bar as ``checkpoints/solved.pt``) and write a checkpoint, evaluating the
snapshots not yet evaluated first. At the end the policy training ended on is evaluated
against the naive agent into ``eval/``.

SIGINT or SIGTERM finishes the current batch of updates, writes a checkpoint and exits;
``python -m migration.train resume=<run dir>`` continues exactly where the checkpoint left off.
"""

from __future__ import annotations

import functools
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.record.loggers.tensorboard import TensorboardLogger
from tqdm import tqdm

from migration import build, schema
from migration.agents.replay import update_priorities
from migration.agents.sac import (
    learning_rate,
    make_loss,
    make_optimizers,
    make_update,
    policy_snapshot,
    set_learning_rate,
)
from migration.atomic import write_json_atomic, write_text_atomic
from migration.checkpoint import load_checkpoint
from migration.checks import ConfigError, DamagedFileError, one_line, require
from migration.evaluate import evaluate_run
from migration.hydra_start import undo_start
from migration.logs import PHASES, EpisodeLog, EvaluationLog, keep_failures
from migration.metrics import is_solved
from migration.persistence import TrainingState, compare_with_checkpoint, resumed_config
from migration.rollouts import evaluate_snapshots
from migration.run_folder import BEST, SOLVED, RunFolder, RunFolderBusy, final_checkpoint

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

schema.register()


class TrainingError(RuntimeError):
    """Training cannot go on (a non-finite loss, a checkpoint that does not fit)."""


def train(cfg: schema.TrainConfig, run_dir: Path, resume: bool = False) -> dict[str, Any] | None:
    """Train per ``cfg`` into ``run_dir`` (continuing its checkpoint if ``resume``).

    Returns the final evaluation's metrics, or None when a signal stopped the run early.
    """
    torch.set_num_threads(cfg.train.threads)
    torch.manual_seed(cfg.seed)
    run = RunFolder(run_dir)
    flow = build.make_flow(cfg.flow)
    state = make_training_state(cfg, flow)
    rng = state.restore(run) if resume else None
    logs = Logs(run, state.progress.frames if resume else None)
    # the validation set's env for S policy snapshots (S = 1: the policy now alone), made once
    # per S; the test set is read only by the final evaluation (evaluate_run)
    eval_env = functools.cache(functools.partial(build.make_validation_env, cfg, flow))
    multistep = build.make_multistep(cfg.agent)
    collector = build.make_collector(cfg, state.env, state.actor, state.progress.frames)
    if rng is not None:  # after the collector, whose construction draws random numbers
        torch.set_rng_state(rng)
    progress = state.progress
    bar = tqdm(total=cfg.train.total_frames, initial=progress.frames, unit="frame")
    clock = PhaseClock()
    snapshots: list[Snapshot] = []  # of the policy since the last evaluation, in update order
    with Interrupt() as interrupt:
        for batch in collector if progress.frames < cfg.train.total_frames else []:
            clock.lap("collect")
            store_batch(state, batch, multistep, logs)
            last = progress.frames >= cfg.train.total_frames
            snapshots += update(state, cfg, logs, clock)
            scheduled = progress.frames - progress.last_eval >= cfg.train.eval_every_frames or last
            if scheduled:
                progress.last_eval = progress.frames
                policies = with_policy_now(state, snapshots)
                evaluate_and_keep_best(state, cfg, eval_env, run, logs, clock, bar, policies)
                snapshots = []
            stop = scheduled and cfg.train.stop_when_solved and progress.first_solved is not None
            bar.update(batch.numel())
            due = progress.frames - progress.last_checkpoint >= cfg.train.checkpoint_every_frames
            if due or last or stop or interrupt.signum is not None:
                if snapshots:  # none outlives a checkpoint: a resumed run evaluates the same
                    evaluate_and_keep_best(
                        state, cfg, eval_env, run, logs, clock, bar, snapshots, now=False
                    )
                    snapshots = []
                checkpoint(state, cfg, run, logs, clock)
            if interrupt.signum is not None or stop:
                break
    bar.close()
    collector.shutdown()
    if interrupt.signum is not None:
        name = signal.Signals(interrupt.signum).name
        print(
            f"{name}: stopped after {progress.frames} frames; checkpoint written.\n"
            f"resume with: python -m migration.train resume={run.root}",
            file=sys.stderr,
        )
        return None
    if progress.last_checkpoint != progress.frames:
        checkpoint(state, cfg, run, logs, clock)
    final = final_checkpoint(cfg.train.stop_when_solved, progress.first_solved is not None)
    return evaluate_run(run.root, final)


def make_training_state(cfg: schema.TrainConfig, flow) -> TrainingState:
    """The environment, networks, loss, optimisers and replay buffer of a fresh run."""
    env = build.make_env(cfg, flow)
    actor, qvalue = build.make_networks(cfg.agent, env, cfg.device)
    loss, target_updater = make_loss(actor, qvalue, cfg.agent)
    optimizers = make_optimizers(loss, cfg.agent.lr, fused=cfg.agent.fused_adam)
    return TrainingState(
        actor=actor,
        loss=loss,
        target_updater=target_updater,
        optimizers=optimizers,
        update=make_update(loss, optimizers, cfg.agent),
        env=env,
        buffer=build.make_replay_buffer(cfg.agent, cfg.device),
    )


def store_batch(state: TrainingState, batch: TensorDictBase, multistep, logs: Logs) -> None:
    """Put a collected batch ``[N, T]`` into the replay buffer; log the episodes that ended."""
    frames_before = state.progress.frames
    state.progress.frames += batch.numel()
    transitions = batch.select(*TRANSITION_KEYS)
    if multistep is not None:
        transitions = multistep(transitions).exclude("gamma", "nonterminal")
    state.buffer.extend(transitions.reshape(-1))
    for frame, ret, outcome, _, energy, _ in logs.episodes.add(batch, frames_before):
        logs.scalar("episode/return", ret, frame)
        logs.scalar("episode/success", outcome == "arrived", frame)
        logs.scalar("episode/E_propel", energy, frame)


class Snapshot(NamedTuple):
    """The policy network's parameters (:func:`policy_snapshot`) after ``updates`` updates, with
    ``frames`` collected."""

    frames: int
    updates: int
    parameters: TensorDictBase


def update(
    state: TrainingState, cfg: schema.TrainConfig, logs: Logs, clock: PhaseClock
) -> list[Snapshot]:
    """The gradient steps this batch owes (``agent.updates_per_frame`` per frame collected).

    Returns a :class:`Snapshot` of the policy after each of them that brings the update count
    to a multiple of ``train.eval_snapshot_every`` (none if 0), for the next evaluation.
    """
    progress = state.progress
    snapshot_every = cfg.train.eval_snapshot_every
    snapshots = []
    if progress.frames < cfg.train.init_random_frames:
        return snapshots
    progress.updates_owed += (
        cfg.env.num_agents * cfg.train.steps_per_batch * cfg.agent.updates_per_frame
    )
    lr = learning_rate(cfg.agent.lr, cfg.agent.lr_final, progress.frames / cfg.train.total_frames)
    set_learning_rate(state.optimizers, lr)  # from progress alone, so resuming keeps it
    steps = int(progress.updates_owed)
    for _ in range(steps):
        batch = state.buffer.sample()
        losses = state.update(batch)  # writes each transition's TD error into the batch
        update_priorities(state.buffer, batch)
        state.target_updater.step()
        progress.updates += 1
        if snapshot_every and progress.updates % snapshot_every == 0:
            snapshots.append(
                Snapshot(progress.frames, progress.updates, policy_snapshot(state.actor))
            )
    progress.updates_owed -= steps
    clock.lap("update")
    if steps:
        if not all(torch.isfinite(v).all() for v in losses.values()):
            raise TrainingError(
                f"a SAC loss became NaN or infinite at update {progress.updates} "
                f"(frame {progress.frames}); the last good checkpoint is kept in "
                f"{logs.run.checkpoints}. Try a lower agent.lr or another seed."
            )
        for key, value in losses.items():
            logs.scalar(f"train/{key}", value, progress.frames)
        logs.scalar("train/lr", lr, progress.frames)
        clock.lap("log")
    return snapshots


def with_policy_now(state: TrainingState, snapshots: list[Snapshot]) -> list[Snapshot]:
    """``snapshots`` and last the policy now (which replaces a snapshot taken at this update)."""
    progress = state.progress
    now = Snapshot(progress.frames, progress.updates, policy_snapshot(state.actor))
    return [s for s in snapshots if s.updates < now.updates] + [now]


def evaluate_and_keep_best(
    state: TrainingState,
    cfg,
    eval_env,
    run: RunFolder,
    logs: Logs,
    clock: PhaseClock,
    bar,
    policies: list[Snapshot],
    now: bool = True,
) -> None:
    """Evaluate the deterministic ``policies`` (in update order) in one batched rollout; keep
    the best return as best.pt and the first to meet the bar as solved.pt; log a row for each,
    and, where the last one is the policy ``now`` (a scheduled evaluation), its metrics to
    TensorBoard and the progress bar."""
    progress = state.progress
    evaluations = evaluate_snapshots(
        eval_env(len(policies)), state.actor, [policy.parameters for policy in policies]
    )
    clock.lap("eval")
    keep_failures(run.failures_pt, evaluations, [policy.frames for policy in policies])
    for policy, evaluation in zip(policies, evaluations, strict=True):
        metrics = evaluation.metrics
        solved = is_solved(metrics, cfg.solved)
        metrics.update(frames=policy.frames, updates=policy.updates, solved=solved)
        if metrics["return"] > progress.best_return:
            progress.best_return = metrics["return"]
            state.save_policy(run.checkpoint(BEST), metrics, policy.parameters)
        if solved and progress.first_solved is None:
            progress.first_solved = policy.frames
            state.save_policy(run.checkpoint(SOLVED), metrics, policy.parameters)
    clock.lap("checkpoint")
    # the loop's seconds up to here, all of them in the phases' columns, the same in each row
    clocks = {f"{phase}_s": clock.seconds[phase] for phase in PHASES}
    clocks.update(wall_time=clock.elapsed(), unix_time=time.time())
    for evaluation in evaluations:
        evaluation.metrics.update(clocks)
    logs.evaluations.add(*(evaluation.metrics for evaluation in evaluations))
    metrics = evaluations[-1].metrics
    if now:
        for key in ("return", "success_rate", "energy_ratio", "angle_correlation"):
            if metrics[key] is not None:
                logs.scalar(f"eval/{key}", metrics[key], progress.frames)
        bar.set_postfix(
            eval_return=f"{metrics['return']:.2f}",
            best=f"{progress.best_return:.2f}",
            solved=progress.first_solved is not None,
        )
    clock.lap("log")


def checkpoint(state: TrainingState, cfg, run: RunFolder, logs: Logs, clock: PhaseClock) -> None:
    """The logs up to now, then the training state that commits them: a kill in between
    leaves logs ahead of the checkpoint, which a resumed run cuts back to it."""
    logs.flush()
    state.save(run, cfg)
    clock.lap("checkpoint")


class Logs:
    """The run's episode and evaluation logs and its TensorBoard scalars; the scalars are held
    back until the next checkpoint, so that a resumed run neither repeats nor misses a step."""

    def __init__(self, run: RunFolder, resumed_at: int | None):
        self.run = run
        self.episodes = EpisodeLog(run.episodes_csv)
        self.evaluations = EvaluationLog(run.evaluations_csv)
        if resumed_at is not None:
            self.episodes.load(resumed_at)
            self.evaluations.load(resumed_at)
        self.tensorboard = TensorboardLogger(exp_name="tensorboard", log_dir=str(run.tensorboard))
        self.pending: list[tuple[str, float, int]] = []

    def scalar(self, name: str, value: float, step: int) -> None:
        self.pending.append((name, float(value), int(step)))

    def flush(self) -> None:
        self.episodes.write()
        for name, value, step in self.pending:
            self.tensorboard.log_scalar(name, value, step=step)
        self.tensorboard.experiment.flush()
        self.pending.clear()


class PhaseClock:
    """Wall-clock seconds spent in each phase of the loop (:data:`logs.PHASES`): each
    ``lap(phase)`` books the time since the previous lap to ``phase``."""

    def __init__(self):
        self.start = self.mark = time.perf_counter()
        self.seconds = dict.fromkeys(PHASES, 0.0)

    def lap(self, phase: str) -> None:
        now = time.perf_counter()
        self.seconds[phase] += now - self.mark
        self.mark = now

    def elapsed(self) -> float:
        """Seconds from this process's start of training to the last lap (the sum of the
        phases' seconds)."""
        return self.mark - self.start


class Interrupted(BaseException):
    """SIGINT or SIGTERM outside the training loop (setting up, or the final evaluation), where
    every file is written atomically and the checkpoint is already whole."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class Interrupt:
    """Turns SIGINT and SIGTERM into a request to stop at the next safe point (``signum``), or
    with ``at_once`` into :class:`Interrupted`, raised wherever the process is."""

    def __init__(self, at_once: bool = False):
        self.at_once = at_once
        self.signum: int | None = None

    def __enter__(self) -> Interrupt:
        self._previous = {
            s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)
        }
        return self

    def _handle(self, signum, frame) -> None:
        if self.at_once:
            raise Interrupted(signum)
        self.signum = signum

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> dict[str, Any] | None:
    """Check the config, take the run folder and train into it; a refusal or a failure is one
    line on stderr and exit status 2, or in a sweep (``-m``) a ``failed.json`` in the job's
    folder and the next job."""
    debug = bool(cfg.get("debug", False))
    run = RunFolder(HydraConfig.get().runtime.output_dir)
    sweep = HydraConfig.get().mode == RunMode.MULTIRUN
    try:
        with Interrupt(at_once=True):
            if sweep and cfg.get("resume_jobs") and (kept := finished_metrics(run)) is not None:
                put_back_hydra_files(run, load_checkpoint(run.last))
                print(f"job {run.root} is finished: its run is kept")
                return kept
            config = checked_config(cfg, run, continue_job=sweep and bool(cfg.get("resume_jobs")))
            with run.writer_lock():
                metrics = train(config, run.root, resume=bool(config.resume))
    except Interrupted as stop:
        if run.has_checkpoint():
            resume = f"resume with: python -m migration.train resume={run.root}"
            print(f"{stop}: stopped before the run was complete; its last checkpoint is whole; "
                  f"{resume}", file=sys.stderr)  # fmt: skip
        else:
            undo_start(run.root)
            print(f"{stop}: stopped before any checkpoint; nothing to resume", file=sys.stderr)
        sys.exit(128 + stop.signum)
    except (ConfigError, DamagedFileError, TrainingError, RunFolderBusy, OSError) as error:
        if debug:
            raise
        print(f"error: {error}", file=sys.stderr)
        undo_start(run.root)  # what this start created, and only that; a checkpoint stays
        if sweep:  # record it and go on with the sweep's next job
            write_json_atomic(run.failed_json, {"error": str(error), "type": type(error).__name__})
            return None
        sys.exit(2)
    except Exception as error:  # a failure no check foresaw: a sweep records it and goes on
        if not sweep or debug:
            raise
        print(f"error: {one_line(error)}", file=sys.stderr)
        write_json_atomic(run.failed_json, {"error": one_line(error), "type": type(error).__name__})
        return None
    if metrics is None:  # stopped by a signal, checkpoint written
        sys.exit(0)
    summary = ", ".join(
        f"{k}={metrics[k]:.3g}" if isinstance(metrics[k], float) else f"{k}={metrics[k]}"
        for k in ("success_rate", "arrival_time", "return", "energy_ratio", "angle_correlation")
    )
    print(f"evaluation of {metrics['checkpoint']}: {summary}\nrun folder: {run.root}")
    return metrics


def finished_metrics(run: RunFolder) -> dict[str, Any] | None:
    """The final evaluation's metrics of a finished run in ``run`` (its ``eval/metrics.json``,
    written last, beside its checkpoint), None where there is none."""
    path = run.metrics_json(run.root / "eval")
    if not (path.is_file() and run.has_checkpoint()):
        return None
    try:
        return json.loads(path.read_text())
    except ValueError:
        return None  # damaged: the job runs again


def checked_config(
    cfg: DictConfig, run: RunFolder, continue_job: bool = False
) -> schema.TrainConfig:
    """The typed, validated config of a start into ``run`` (Hydra's output folder): a resume
    writes into the folder it resumes, and a fresh run into a folder holding no run; with
    ``continue_job`` (a sweep's job, ``resume_jobs``) a folder holding a checkpoint of the same
    config is resumed. The config Hydra wrote into the run's ``.hydra/`` is then rewritten with
    its interpolations resolved, so that the folder holds the values the run used and no
    reference to this machine."""
    choices = HydraConfig.get().runtime.choices
    require(
        choices.get("agent") in schema.AGENTS,
        "agent",
        choices.get("agent"),
        f"one of {sorted(schema.AGENTS)}",
    )
    config = schema.typed_config(cfg)
    if config.resume:
        overridden = [o.split("=", 1)[0].lstrip("+~") for o in HydraConfig.get().overrides.task]
        config = resumed_config(config, overridden)
        require(
            Path(config.resume).resolve() == run.root.resolve(),
            "resume",
            config.resume,
            f"the output folder, not {run.root}: a resumed run writes into its own folder",
        )
    elif continue_job and run.has_checkpoint():
        config = continued_job_config(config, run)
    else:
        require(
            not run.has_checkpoint(),
            "hydra.run.dir",
            str(run.root),
            "a folder holding no training run (continue it with resume=<folder>)",
        )
    schema.validate(config)
    hydra = HydraConfig.get()
    write_resolved(cfg, Path(hydra.runtime.output_dir) / hydra.output_subdir)
    return config


def continued_job_config(config: schema.TrainConfig, run: RunFolder) -> schema.TrainConfig:
    """``config`` set to resume the checkpoint of a sweep's job in ``run``, which must have been
    trained with the same config (but its budget and threads); the ``.hydra/`` files Hydra has
    just rewritten for the job are put back as the checkpoint keeps them."""
    saved = load_checkpoint(run.last)
    compare_with_checkpoint(config, saved.get("config", {}), run)
    put_back_hydra_files(run, saved)
    run.failed_json.unlink(missing_ok=True)  # an earlier try of the job failed after a checkpoint
    config.resume = str(run.root)
    return config


def put_back_hydra_files(run: RunFolder, saved: dict[str, Any]) -> None:
    """Put back the ``.hydra/`` files of ``run``'s start as its checkpoint ``saved`` keeps them,
    where Hydra has just rewritten them for a sweep's job run again."""
    for name, text in saved.get("hydra_files", {}).items():
        write_text_atomic(run.hydra / Path(name).name, text)


def write_resolved(cfg: DictConfig, hydra_dir: Path) -> None:
    """Rewrite ``hydra_dir/config.yaml`` with ``cfg``'s interpolations resolved, where it has
    any (Hydra writes them as given)."""
    resolved = OmegaConf.to_yaml(cfg, resolve=True)
    if resolved != OmegaConf.to_yaml(cfg):
        write_text_atomic(hydra_dir / "config.yaml", resolved)


if __name__ == "__main__":
    main()
