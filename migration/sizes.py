"""What a training allocates, in bytes, from its config alone (before anything is built): the
estimates :func:`migration.schema.check_memory` holds against this machine's memory, and
``python -m migration.open_loop`` its search's."""

from __future__ import annotations

import math
from typing import Any


def observation_size(cfg: Any) -> int:
    """Entries of an agent's observation (:class:`migration.envs.MigrationEnv`)."""
    env = cfg.env
    return 5 + 2 * env.observe_goal + 2 * env.observe_phase + env.observe_temperature


def frame_bytes(cfg: Any) -> int:
    """Bytes of one agent step in a collector batch or an evaluation's rollout: its entries
    besides the two observations (164 bytes, as measured on this environment) and those."""
    return 164 + 2 * 4 * observation_size(cfg)


def collector_batch_bytes(cfg: Any) -> int:
    """Bytes of a collector batch of ``env.num_agents x train.steps_per_batch`` frames, twice:
    the batch and what the replay buffer's extension copies of it."""
    return 2 * cfg.env.num_agents * cfg.train.steps_per_batch * frame_bytes(cfg)


def episode_steps(cfg: Any) -> int:
    return math.ceil(cfg.env.t_max / cfg.env.dt - 1e-6)


def evaluation_bytes(cfg: Any, agents: int) -> int:
    """Bytes of an evaluation's rollout of ``agents`` episodes: every step of each (the steps
    and their stack, :func:`migration.rollouts.rollout_until_all_done`)."""
    return 2 * agents * episode_steps(cfg) * frame_bytes(cfg)


def updates_per_evaluation(cfg: Any) -> float:
    """Gradient updates between two evaluations: the frames of the whole collector batches
    between them times ``agent.updates_per_frame``."""
    batch_frames = cfg.env.num_agents * cfg.train.steps_per_batch
    frames = math.ceil(cfg.train.eval_every_frames / batch_frames) * batch_frames
    return frames * cfg.agent.updates_per_frame


def snapshots_per_evaluation(cfg: Any) -> int:
    """Policies one evaluation rolls out: a snapshot every ``train.eval_snapshot_every``
    updates since the last evaluation, and the policy now."""
    every = cfg.train.eval_snapshot_every
    return 1 + (math.floor(updates_per_evaluation(cfg) / every) if every else 0)


def snapshots_bytes(cfg: Any) -> int:
    """Bytes of the policy snapshots of one evaluation: the actor's float32 parameters each."""
    widths = [observation_size(cfg), *cfg.agent.hidden_sizes, 4]  # loc and scale of 2 actions
    parameters = sum((a + 1) * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    return (snapshots_per_evaluation(cfg) - 1) * 4 * parameters


def update_bytes(cfg: Any) -> int:
    """Bytes of one SAC update's activations (float32): the actor and the critics, their targets
    and their gradients, about 32 values per hidden unit of a transition of the batch."""
    return cfg.agent.batch_size * (32 * sum(cfg.agent.hidden_sizes) + frame_bytes(cfg))


def replay_buffer_bytes(cfg: Any) -> int:
    """Bytes of a full replay buffer: per transition two observations, the action and the
    reward (float32) and three flags (bool)."""
    return cfg.agent.buffer_size * ((2 * observation_size(cfg) + 2 + 1) * 4 + 3)
