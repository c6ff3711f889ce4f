"""Saving and restoring a training in its run folder: the one place that puts the checkpoint
format (:mod:`migration.checkpoint`) into the folder's layout (:mod:`migration.run_folder`).

``checkpoints/last.pt`` holds the whole training state (:class:`TrainingState`) with the replay
buffer in a folder beside it, the config and the ``.hydra/`` files the run started with;
``best.pt`` and ``solved.pt`` hold a policy and the evaluation that chose it. A resumed run reads
back the config it was trained with (:func:`resumed_config`), with the few overrides a resume
accepts (:data:`RESUME_OVERRIDES`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.objectives import SACLoss, SoftUpdate

from migration import checkpoint, schema
from migration.agents.sac import policy_network
from migration.atomic import write_text_atomic
from migration.checkpoint import (
    CheckpointError,
    load_buffer,
    load_checkpoint,
    load_state,
    one_adam_state,
    save_buffer,
    save_checkpoint,
)
from migration.checks import require
from migration.envs import MigrationEnv
from migration.logs import cut_tensorboard_events
from migration.run_folder import RunFolder

# What last.pt holds besides its format and digest (best.pt and solved.pt hold a policy).
TRAINING_STATE_KEYS = (
    "actor",
    "loss",
    "optimizers",
    "progress",
    "rng",
    "env_state",
    "buffer",
    "observation_size",
)
# Overrides a resumed run accepts; anything else would change what the checkpoint trained.
RESUME_OVERRIDES = ("resume", "train.total_frames", "train.threads", "debug")


@dataclass
class Progress:
    """Counters of a training run; saved in every checkpoint."""

    frames: int = 0  # environment frames collected (agent steps)
    updates: int = 0  # gradient updates taken
    updates_owed: float = 0.0  # fractional updates carried to the next batch
    best_return: float = -math.inf  # best evaluation return so far (best.pt)
    first_solved: int | None = None  # frames when the first policy to meet `solved` was taken
    last_eval: int = 0  # frames at the last evaluation
    last_checkpoint: int = 0  # frames at the last checkpoint


@dataclass
class TrainingState:
    """Everything a checkpoint saves and restores: the networks (inside the loss), their
    optimisers, the agents in flight with their random generator, the replay buffer and the
    counters."""

    actor: Any
    loss: SACLoss
    target_updater: SoftUpdate
    optimizers: dict[str, torch.optim.Optimizer]
    update: Callable[[TensorDictBase], TensorDictBase]  # one gradient step on a replay batch
    env: MigrationEnv
    buffer: TensorDictReplayBuffer
    progress: Progress = field(default_factory=Progress)

    def save(self, run: RunFolder, config: Any) -> None:
        """Write ``checkpoints/last.pt`` with its replay buffer, in an order a kill cannot break:
        the buffer into a folder of a fresh name (never the live one), then the one atomic
        rename of ``last.pt`` that commits both, then the removal of the older buffers. A kill
        before the rename leaves the previous checkpoint whole; what it wrote is removed at the
        next start (:func:`discard_beyond_checkpoint`)."""
        frames = self.progress.frames
        for name, param in self.loss.named_parameters():
            if not torch.isfinite(param).all():
                raise CheckpointError(f"parameter {name} is not finite at frame {frames}")
        buffer_dir = run.new_buffer_dir(frames)
        saved_buffer = save_buffer(self.buffer, buffer_dir)
        checkpoint.checkpoint_step("buffer written")
        save_checkpoint(
            run.last,
            {
                "actor": self.actor.state_dict(),
                "loss": self.loss.state_dict(),
                "optimizers": {k: opt.state_dict() for k, opt in self.optimizers.items()},
                "progress": asdict(self.progress) | {"last_checkpoint": frames},
                "rng": {"torch": torch.get_rng_state(), "env": self.env.generator.get_state()},
                "env_state": self.env.running_state().to_dict(),
                "buffer": {"dir": buffer_dir.name, **saved_buffer},
                "observation_size": self.env.observation_size,
                "config": OmegaConf.to_container(OmegaConf.structured(config)),
                "hydra_files": run.hydra_files(),
            },
        )
        checkpoint.checkpoint_step("last.pt committed")
        self.progress.last_checkpoint = frames
        run.remove_buffers_except(buffer_dir)
        checkpoint.checkpoint_step("old buffers removed")

    def restore(self, run: RunFolder) -> torch.Tensor:
        """Load ``checkpoints/last.pt`` back, every file verified first, then discard what a
        killed run wrote beyond it; returns the torch RNG state to set once the collector is
        built (its construction draws random numbers)."""
        saved = load_checkpoint(run.last)
        missing = [key for key in TRAINING_STATE_KEYS if key not in saved]
        if missing:
            raise CheckpointError(f"{run.last} is not a training state: it has no {missing}")
        if saved["observation_size"] != self.env.observation_size:
            raise CheckpointError(
                f"the checkpoint's observation has {saved['observation_size']} entries, "
                f"this configuration's {self.env.observation_size}"
            )
        load_state(self.actor, saved["actor"], run.last)
        load_state(self.loss, saved["loss"], run.last)
        optimizers = one_adam_state(saved["optimizers"])
        for key, opt in self.optimizers.items():
            load_state(opt, optimizers[key], run.last)
        self.env.generator.set_state(saved["rng"]["env"])
        self.env.restore(TensorDict(saved["env_state"], batch_size=self.env.batch_size))
        buffer_dir = run.checkpoints / saved["buffer"]["dir"]
        load_buffer(self.buffer, buffer_dir, saved["buffer"])
        self.progress = Progress(**saved["progress"])
        discard_beyond_checkpoint(run, self.progress.frames, buffer_dir)
        return saved["rng"]["torch"]

    def save_policy(self, path: Path, metrics: dict[str, Any], snapshot: TensorDictBase) -> None:
        """``best.pt`` or ``solved.pt``: the actor with the parameters of ``snapshot``
        (:func:`migration.agents.sac.policy_snapshot`), and the evaluation that chose it."""
        with snapshot.to_module(policy_network(self.actor)):
            actor = self.actor.state_dict()
        save_checkpoint(path, {"actor": actor, "metrics": metrics})


def discard_beyond_checkpoint(run: RunFolder, frames: int, live_buffer: Path) -> None:
    """Remove what a killed process wrote after its last checkpoint (at ``frames``, with
    ``live_buffer``): temporary files of unfinished atomic writes, replay buffer folders no
    checkpoint names, and TensorBoard scalars of steps after ``frames`` (which the resumed run
    writes again). ``episodes.csv`` and ``evaluations.csv`` are cut when read."""
    run.remove_temporary_files()
    run.remove_buffers_except(live_buffer)
    for path in run.tensorboard_event_files():
        cut_tensorboard_events(path, frames)


def put_back_hydra_files(run: RunFolder) -> bool:
    """Write back the ``.hydra/`` files kept in ``last.pt`` over those a refused start's Hydra
    wrote (it writes them before any check can run); False if it kept none."""
    kept = load_checkpoint(run.last).get("hydra_files")
    for name, text in (kept or {}).items():
        write_text_atomic(run.hydra / name, text)
    return bool(kept)


def stored_config(run: RunFolder) -> schema.TrainConfig:
    """The typed config the run was trained with (``.hydra/config.yaml``)."""
    if not run.config_yaml.is_file():
        raise FileNotFoundError(f"{run.root} is not a training run folder: no {run.config_yaml}")
    return schema.typed_config(OmegaConf.load(run.config_yaml))


def resumed_config(config: schema.TrainConfig, overridden: list[str]) -> schema.TrainConfig:
    """The stored config of the run named by ``config.resume``, with the overrides a resume
    accepts (``overridden``: the keys given on the command line)."""
    run = RunFolder(config.resume)
    require(run.root.is_dir(), "resume", str(run.root), "an existing training run folder")
    require(
        run.has_checkpoint(), "resume", str(run.root), "a training run folder with a checkpoint"
    )
    for key in overridden:
        require(
            key in RESUME_OVERRIDES or key.startswith("hydra."),
            key,
            "(overridden)",
            f"a resumed run keeps its config; only {RESUME_OVERRIDES}",
        )
    stored = stored_config(run)
    stored.resume = config.resume
    stored.debug = config.debug
    for key in ("total_frames", "threads"):
        if f"train.{key}" in overridden:
            setattr(stored.train, key, getattr(config.train, key))
    return stored
