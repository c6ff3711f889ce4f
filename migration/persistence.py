"""Saving and restoring a training in its run folder: the one place that puts the checkpoint
format (:mod:`migration.checkpoint`) into the folder's layout (:mod:`migration.run_folder`).

``checkpoints/last.pt`` holds the whole training state (:class:`TrainingState`) with the replay
buffer in a folder beside it, the config and the ``.hydra/`` files the run started with;
``best.pt`` and ``solved.pt`` hold a policy and the evaluation that chose it. Every command reads
a run's config through :func:`stored_config`, which treats it as received input; a resumed run
continues with it (:func:`resumed_config`) and the few overrides a resume accepts
(:data:`RESUME_OVERRIDES`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.objectives import SACLoss, SoftUpdate

from migration import checkpoint, schema
from migration.agents.sac import policy_network
from migration.checkpoint import (
    CheckpointError,
    load_buffer,
    load_checkpoint,
    load_state,
    one_adam_state,
    save_buffer,
    save_checkpoint,
)
from migration.checks import ConfigError, one_line, path_within, require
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
        buffer_dir = path_within(
            run.checkpoints, saved["buffer"]["dir"], "the replay buffer folder"
        )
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


# What a stored config may hold in place of a value: train.threads as conf/train.yaml writes it
# (from the environment of the machine it runs on; a received run's threads are not its own).
THREADS_DEFAULT = "${oc.decode:${oc.env:MIGRATION_THREADS,2}}"
# Fields a run's config and its checkpoint's may differ in: what a resume may override.
UNCOMPARED = ("resume", "resume_jobs", "debug", "train.total_frames", "train.threads")


def stored_config(run: RunFolder) -> schema.TrainConfig:
    """The typed, validated config the run was trained with (``.hydra/config.yaml``), checked
    against the config its checkpoint ``last.pt`` was written with, which is the authority.

    A received folder's config is input: it is refused (:class:`ConfigError`, one line naming
    the field) where it holds an interpolation (``${...}`` is never resolved: it could read the
    environment), where it is not a mapping of the schema's fields and types, where a value is
    out of range (:func:`migration.schema.validate`, as for a fresh run), and where a field
    differs from the checkpoint's (all but :data:`UNCOMPARED`). ``train.total_frames`` and
    ``train.threads`` are the checkpoint's (the last start's, a resume may have changed them);
    ``train.threads`` as conf/train.yaml writes it (:data:`THREADS_DEFAULT`) is 2 without one.
    """
    if not run.config_yaml.is_file():
        raise FileNotFoundError(f"{run.root} is not a training run folder: no {run.config_yaml}")
    saved = load_checkpoint(run.last).get("config") if run.has_checkpoint() else None
    tree = OmegaConf.to_container(read_stored_yaml(run.config_yaml), resolve=False)
    train = tree.get("train")
    if isinstance(train, dict) and train.get("threads") == THREADS_DEFAULT:
        train["threads"] = (saved or {}).get("train", {}).get("threads", 2)
    refuse_interpolations(tree, str(run.config_yaml))
    config = typed_stored_config(OmegaConf.create(tree), str(run.config_yaml))
    schema.validate(config, training=False)  # a resume validates it again, as a training
    if isinstance(saved, dict):
        compare_with_checkpoint(config, saved, run)
        for key in ("total_frames", "threads"):  # the last start's, which the checkpoint has
            if key in saved.get("train", {}):
                setattr(config.train, key, saved["train"][key])
    return config


def read_stored_yaml(path: Path) -> DictConfig:
    """A stored YAML mapping, unresolved; anything else is refused in one line."""
    try:
        raw = OmegaConf.load(path)
    except (OSError, ValueError, yaml.YAMLError, OmegaConfBaseException) as error:
        raise ConfigError(f"{path} is not a readable config ({one_line(error)})") from None
    if not isinstance(raw, DictConfig) or len(raw) == 0:
        raise ConfigError(f"{path} is not a readable config (not a mapping of fields)")
    return raw


def refuse_interpolations(tree: Any, where: str, prefix: str = "") -> None:
    """Refuse any ``${...}`` value in a received config (its unresolved container), naming its
    field."""
    for key, value in tree.items() if isinstance(tree, dict) else enumerate(tree):
        name = f"{prefix}{key}"
        if isinstance(value, dict | list):
            refuse_interpolations(value, where, f"{name}.")
        elif isinstance(value, str) and "${" in value:
            require(False, name, value, f"a value, not an interpolation (in {where})")


def typed_stored_config(raw: DictConfig, where: str) -> schema.TrainConfig:
    """:func:`migration.schema.typed_config` of a stored config; a value of the wrong type or a
    config that lacks the flow or the agent is refused naming the file."""
    try:
        return schema.typed_config(raw)
    except OmegaConfBaseException as error:
        raise ConfigError(f"{where} does not fit the schema ({one_line(error)})") from None


def compare_with_checkpoint(config: schema.TrainConfig, saved: dict, run: RunFolder) -> None:
    """Refuse a stored config that differs from the checkpoint's in a field both have (a field
    added to the schema since the checkpoint was written is absent there)."""
    ours = flat(OmegaConf.to_container(OmegaConf.structured(config)))
    for key, value in flat(saved).items():
        if key in ours and key not in UNCOMPARED and ours[key] != value:
            require(
                False,
                key,
                ours[key],
                f"{value!r}, as {run.last} was trained with: {run.config_yaml} was changed "
                "under its checkpoint",
            )


def flat(tree: dict, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` as ``{"a.b": 1}``."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def resumed_config(config: schema.TrainConfig, overridden: list[str]) -> schema.TrainConfig:
    """The stored config of the run named by ``config.resume`` (:func:`stored_config`), with the
    overrides a resume accepts (``overridden``: the keys given on the command line)."""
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
