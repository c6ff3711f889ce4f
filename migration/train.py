"""Train a SAC agent to migrate through a flow: ``python -m migration.train [overrides]``.

The loop reads top to bottom: collect a batch from N agents, store it, take gradient steps,
and every so often evaluate the deterministic policy from the task's start (the best evaluation
return is kept as ``checkpoints/best.pt``, the paper's "best model"). At the end the best policy
is evaluated against the naive agent into ``eval/``.
"""

from __future__ import annotations

import csv
import io
import sys
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.postprocs import MultiStep
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.record.loggers.tensorboard import TensorboardLogger
from tqdm import tqdm

from migration import config as schema
from migration.agents.sac import make_actor, make_loss, make_optimizers, make_qvalue, sac_update
from migration.envs import ARRIVED, OUTCOME_NAMES, MigrationEnv, TaskParams
from migration.evaluate import evaluate_policy, evaluate_run, is_solved, make_eval_env
from migration.flows import Flow, make_flow
from migration.io import save_torch_atomic, write_text_atomic

CHECKPOINT_FORMAT = "migration-checkpoint-v1"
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

schema.register()


def task_params(env_cfg: schema.EnvConfig, **overrides: Any) -> TaskParams:
    """The environment's task from the ``env`` config node (``num_agents`` aside)."""
    names = {f.name for f in fields(TaskParams)}
    values = {k: v for k, v in asdict(env_cfg).items() if k in names}
    values.update(start=tuple(env_cfg.start), goal=tuple(env_cfg.goal), **overrides)
    return TaskParams(**values)


def make_agent(cfg: schema.TrainConfig, env: MigrationEnv):
    actor = make_actor(env.observation_size, env.action_spec_unbatched, cfg.agent.hidden_sizes)
    qvalue = make_qvalue(env.observation_size, env.action_spec.shape[-1], cfg.agent.hidden_sizes)
    return actor.to(env.device), qvalue.to(env.device)


class EpisodeLog:
    """Rows of finished training episodes, kept in memory and written atomically as CSV."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[tuple] = []

    def add(self, batch: TensorDictBase, frames_before: int) -> list[tuple]:
        """Append a row per episode that ended in ``batch`` ``[N, T]``; return the new rows."""
        nxt = batch["next"]
        n_agents = batch.shape[0]
        agent, step = nxt["done"].squeeze(-1).nonzero(as_tuple=True)
        ended = nxt[agent, step]
        frames = frames_before + (step + 1) * n_agents
        outcome = ended["outcome"].squeeze(-1)
        arrival = torch.where(outcome == ARRIVED, ended["time"].squeeze(-1), torch.nan)
        new = list(
            zip(
                frames.tolist(),
                ended["episode_reward"].squeeze(-1).tolist(),
                [OUTCOME_NAMES[o] for o in outcome.tolist()],
                arrival.tolist(),
                ended["E_propel"].squeeze(-1).tolist(),
                [int(s) for s in ended["released_at_start"].squeeze(-1).tolist()],
                strict=True,
            )
        )
        new.sort(key=lambda row: row[0])
        self.rows.extend(new)
        return new

    def write(self) -> None:
        text = io.StringIO()
        writer = csv.writer(text)
        writer.writerow(EPISODE_COLUMNS)
        for frame, ret, outcome, arrival, energy, at_start in self.rows:
            arrival_text = "" if arrival != arrival else f"{arrival:.4f}"  # NaN -> empty
            writer.writerow([frame, f"{ret:.6f}", outcome, arrival_text, f"{energy:.6g}", at_start])
        write_text_atomic(self.path, text.getvalue())


def save_checkpoint(path: Path, actor, loss, optimizers, state: dict[str, Any]) -> None:
    save_torch_atomic(
        path,
        {
            "format": CHECKPOINT_FORMAT,
            "actor": actor.state_dict(),
            "loss": loss.state_dict(),
            "optimizers": {k: opt.state_dict() for k, opt in optimizers.items()},
            **state,
        },
    )


def train(cfg: schema.TrainConfig, run_dir: Path) -> dict[str, Any]:
    """Train per ``cfg`` into ``run_dir``; return the final evaluation's metrics."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.train.threads)
    flow = make_flow(cfg.flow)
    env = MigrationEnv(
        flow, task_params(cfg.env), cfg.env.num_agents, device=cfg.device, seed=cfg.seed
    )
    actor, qvalue = make_agent(cfg, env)
    loss, target_updater = make_loss(actor, qvalue, cfg.agent)
    optimizers = make_optimizers(loss, cfg.agent.lr)
    collector = Collector(
        TransformedEnv(env, RewardSum()),
        actor,
        frames_per_batch=cfg.env.num_agents * cfg.train.steps_per_batch,
        total_frames=cfg.train.total_frames,
        init_random_frames=cfg.train.init_random_frames,
        device=cfg.device,
    )
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.agent.buffer_size, device=cfg.device),
        batch_size=cfg.agent.batch_size,
    )
    # n-step targets: MultiStep rewrites "next" n steps ahead and sets steps_to_next_obs,
    # which SACLoss's TD(0) estimator reads as gamma ** steps_to_next_obs.
    multistep = MultiStep(cfg.agent.gamma, cfg.agent.n_steps) if cfg.agent.n_steps > 1 else None
    eval_env = make_eval_env(cfg, flow)
    logger = TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir))
    episodes = EpisodeLog(run_dir / "episodes.csv")
    checkpoints = run_dir / "checkpoints"

    frames, updates, updates_owed = 0, 0, 0.0
    best_return, last_eval, last_checkpoint = -float("inf"), 0, 0
    start_time = time.perf_counter()
    progress = tqdm(total=cfg.train.total_frames, unit="frame", dynamic_ncols=True)
    for batch in collector:
        frames_before, frames = frames, frames + batch.numel()
        transitions = batch.select(*TRANSITION_KEYS)
        if multistep is not None:
            transitions = multistep(transitions).exclude("gamma", "nonterminal")
        buffer.extend(transitions.reshape(-1))
        for frame, ret, outcome, _, energy, _ in episodes.add(batch, frames_before):
            logger.log_scalar("episode/return", ret, step=frame)
            logger.log_scalar("episode/success", float(outcome == "arrived"), step=frame)
            logger.log_scalar("episode/E_propel", energy, step=frame)

        if frames >= cfg.train.init_random_frames:
            updates_owed += batch.numel() * cfg.agent.updates_per_frame
            for _ in range(int(updates_owed)):
                losses = sac_update(loss, optimizers, buffer.sample())
                target_updater.step()
                updates += 1
            updates_owed -= int(updates_owed)
            if updates:
                for key, value in losses.items():
                    logger.log_scalar(f"train/{key}", float(value), step=frames)

        solved = False
        if frames - last_eval >= cfg.train.eval_every_frames or frames >= cfg.train.total_frames:
            last_eval = frames
            metrics, _, _ = evaluate_policy(eval_env, actor, asdict(cfg.flow))
            metrics.update(frames=frames, updates=updates)
            metrics["wall_time"] = time.perf_counter() - start_time
            for key in ("return", "success_rate", "energy_ratio", "angle_correlation"):
                if metrics[key] is not None:
                    logger.log_scalar(f"eval/{key}", metrics[key], step=frames)
            solved = is_solved(metrics, cfg.solved)
            metrics["solved"] = solved
            if metrics["return"] > best_return:
                best_return = metrics["return"]
                save_torch_atomic(
                    checkpoints / "best.pt",
                    {"format": CHECKPOINT_FORMAT, "actor": actor.state_dict(), "metrics": metrics},
                )
            log_evaluation(run_dir / "evaluations.csv", metrics)
            episodes.write()
            progress.set_postfix(
                eval_return=f"{metrics['return']:.2f}",
                best=f"{best_return:.2f}",
                arrived=metrics["success_rate"] == 1.0,
            )
        if frames - last_checkpoint >= cfg.train.checkpoint_every_frames or solved:
            last_checkpoint = frames
            state = {"frames": frames, "updates": updates, "best_return": best_return}
            save_checkpoint(checkpoints / "last.pt", actor, loss, optimizers, state)
        progress.update(batch.numel())
        if solved and cfg.train.stop_when_solved:
            break
    progress.close()
    collector.shutdown()

    state = {"frames": frames, "updates": updates, "best_return": best_return}
    save_checkpoint(checkpoints / "last.pt", actor, loss, optimizers, state)
    episodes.write()
    return evaluate_run(run_dir)


EVALUATION_COLUMNS = (
    "frames",
    "updates",
    "wall_time",
    "return",
    "success_rate",
    "arrival_time",
    "energy_ratio",
    "angle_correlation",
    "solved",
)


def log_evaluation(path: Path, metrics: dict[str, Any]) -> None:
    """Append one row to ``evaluations.csv`` (rewritten atomically)."""
    old = path.read_text() if path.exists() else ",".join(EVALUATION_COLUMNS) + "\n"
    row = ",".join("" if metrics[k] is None else str(metrics[k]) for k in EVALUATION_COLUMNS)
    write_text_atomic(path, old + row + "\n")


def load_config(run_dir: Path) -> schema.TrainConfig:
    """The typed config a run folder was trained with (``.hydra/config.yaml``)."""
    path = run_dir / ".hydra" / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a training run folder: no {path}")
    raw = OmegaConf.load(path)
    base = schema.TrainConfig(
        flow=schema.FLOWS[raw.flow.name](), agent=schema.AGENTS[raw.agent.name]()
    )
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(base), raw))


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load one of our checkpoints without executing code (``weights_only=True``)."""
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # any unpickling failure: not a file of ours
        raise ValueError(f"{path} is not a migration checkpoint ({type(error).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a migration checkpoint (format {CHECKPOINT_FORMAT})")
    return data


def load_run(run_dir: Path, checkpoint: str = "best.pt") -> tuple[schema.TrainConfig, Flow, Any]:
    """Config, flow and trained actor of a run folder."""
    cfg = load_config(run_dir)
    flow = make_flow(cfg.flow)
    probe = MigrationEnv(flow, task_params(cfg.env), num_agents=1, device=cfg.device)
    actor, _ = make_agent(cfg, probe)
    actor.load_state_dict(load_checkpoint(run_dir / "checkpoints" / checkpoint)["actor"])
    return cfg, flow, actor


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> dict[str, Any]:
    config: schema.TrainConfig = OmegaConf.to_object(cfg)
    try:
        schema.validate(config)
    except schema.ConfigError as error:
        if config.debug:
            raise
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    metrics = train(config, run_dir)
    summary = ", ".join(
        f"{k}={metrics[k]:.3g}" if isinstance(metrics[k], float) else f"{k}={metrics[k]}"
        for k in ("success_rate", "arrival_time", "return", "energy_ratio", "angle_correlation")
    )
    print(f"evaluation of best.pt: {summary}\nrun folder: {run_dir}")
    return metrics


if __name__ == "__main__":
    main()
