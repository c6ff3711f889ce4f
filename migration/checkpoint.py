"""The training state, saved and restored together; checkpoints and the on-disk replay buffer,
written atomically and read without running code.

A checkpoint is a ``torch.save`` of plain containers of tensors and numbers, loaded back with
``torch.load(weights_only=True)``, which refuses any pickled object that is not one of those.
The replay buffer is kept as TensorDict memory maps (raw arrays plus JSON metadata): no pickle.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.objectives import SACLoss, SoftUpdate

from migration.atomic import save_torch_atomic
from migration.envs import MigrationEnv

if TYPE_CHECKING:
    from migration.run_folder import RunFolder

CHECKPOINT_FORMAT = "migration-checkpoint-v1"


class CheckpointError(ValueError):
    """A file that is not one of our checkpoints, or one from another configuration."""


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    save_torch_atomic(path, {"format": CHECKPOINT_FORMAT, **payload})


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load one of our checkpoints without executing code (``weights_only=True``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # an unpickling refusal or a damaged file: not ours to trust
        reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else ""
        raise CheckpointError(
            f"{path} is not a migration checkpoint ({type(error).__name__}: {reason})"
        ) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a migration checkpoint (format {CHECKPOINT_FORMAT})")
    return data


def save_buffer(buffer: TensorDictReplayBuffer, directory: Path) -> dict[str, Any]:
    """Write the buffer's transitions under ``directory`` (via a temporary folder and a rename).

    Returns what :func:`load_buffer` needs besides the folder: its size and the writer's state.
    """
    size = len(buffer)
    tmp = directory.with_name(directory.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    if size:
        buffer.storage[:size].memmap(prefix=tmp)
    else:
        tmp.mkdir(parents=True)
    shutil.rmtree(directory, ignore_errors=True)
    tmp.rename(directory)
    return {"size": size, "writer": dict(buffer.writer.state_dict())}


def load_buffer(buffer: TensorDictReplayBuffer, directory: Path, saved: dict[str, Any]) -> None:
    """Refill an empty buffer with what :func:`save_buffer` wrote, in the same slots."""
    if saved["size"]:
        if not (directory / "meta.json").is_file():
            raise FileNotFoundError(f"the replay buffer of this checkpoint is missing: {directory}")
        data = TensorDict.load_memmap(directory)
        if data.shape[0] != saved["size"]:
            raise CheckpointError(f"{directory} holds {data.shape[0]} transitions, not {saved}")
        buffer.extend(data.clone())
    buffer.writer.load_state_dict(saved["writer"])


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
        """Write ``checkpoints/last.pt`` with its replay buffer; older buffers are removed."""
        for name, param in self.loss.named_parameters():
            if not torch.isfinite(param).all():
                raise CheckpointError(
                    f"parameter {name} is not finite at frame {self.progress.frames}"
                )
        buffer_dir = run.buffer_dir(self.progress.frames)
        saved_buffer = save_buffer(self.buffer, buffer_dir)
        save_checkpoint(
            run.last,
            {
                "actor": self.actor.state_dict(),
                "loss": self.loss.state_dict(),
                "optimizers": {k: opt.state_dict() for k, opt in self.optimizers.items()},
                "progress": asdict(self.progress),
                "rng": {"torch": torch.get_rng_state(), "env": self.env.generator.get_state()},
                "env_state": self.env.running_state().to_dict(),
                "buffer": {"dir": buffer_dir.name, **saved_buffer},
                "observation_size": self.env.observation_size,
                "config": OmegaConf.to_container(OmegaConf.structured(config)),
            },
        )
        for path in run.buffer_dirs():
            if path != buffer_dir:
                shutil.rmtree(path, ignore_errors=True)
        self.progress.last_checkpoint = self.progress.frames

    def restore(self, run: RunFolder) -> torch.Tensor:
        """Load ``checkpoints/last.pt`` back; returns the torch RNG state to set once the
        collector is built (its construction draws random numbers)."""
        saved = load_checkpoint(run.last)
        if saved["observation_size"] != self.env.observation_size:
            raise CheckpointError(
                f"the checkpoint's observation has {saved['observation_size']} entries, "
                f"this configuration's {self.env.observation_size}"
            )
        self.actor.load_state_dict(saved["actor"])
        self.loss.load_state_dict(saved["loss"])
        for key, opt in self.optimizers.items():
            opt.load_state_dict(saved["optimizers"][key])
        self.env.generator.set_state(saved["rng"]["env"])
        self.env.restore(TensorDict(saved["env_state"], batch_size=self.env.batch_size))
        load_buffer(self.buffer, run.checkpoints / saved["buffer"]["dir"], saved["buffer"])
        self.progress = Progress(**saved["progress"])
        return saved["rng"]["torch"]

    def save_policy(self, path: Path, metrics: dict[str, Any]) -> None:
        """``best.pt`` or ``solved.pt``: the actor and the evaluation that chose it."""
        save_checkpoint(path, {"actor": self.actor.state_dict(), "metrics": metrics})
