"""Everything a run builds from its config, each in one place: the flow, the task, the training
and evaluation environments, the networks (and a trained policy from its checkpoint), the replay
buffer and the collector."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.data.postprocs import MultiStep

from migration import schema
from migration.agents.replay import PrioritizedSampler
from migration.agents.sac import SACConfig, make_actor, make_qvalue
from migration.checkpoint import load_checkpoint, load_state
from migration.envs import MigrationEnv, TaskParams
from migration.flows import Flow


def make_flow(flow_cfg: Any) -> Flow:
    """The flow a ``flow`` config node describes (its schema's ``build()``)."""
    return flow_cfg.build()


def task_params(env_cfg: schema.EnvConfig, **overrides: Any) -> TaskParams:
    """The environment's task from the ``env`` config node (``num_agents`` aside)."""
    values = {f.name: getattr(env_cfg, f.name) for f in fields(TaskParams)}
    values.update(start=tuple(env_cfg.start), goal=tuple(env_cfg.goal))
    for name in ("start_box", "goal_box"):
        box = getattr(env_cfg, name)
        values[name] = None if box is None else tuple(box)
    return TaskParams(**{**values, **overrides})


def make_env(cfg: schema.TrainConfig, flow: Flow) -> MigrationEnv:
    """The training environment: ``env.num_agents`` agents with the exploring starts."""
    return MigrationEnv(
        flow, task_params(cfg.env), cfg.env.num_agents, device=cfg.device, seed=cfg.seed
    )


def make_eval_env(cfg: schema.TrainConfig, flow: Flow, copies: int = 1) -> MigrationEnv:
    """One agent per evaluation episode, all released at the task's start, each at its own
    release time of the flow (:func:`evaluation_release_times`); a task with random origins
    and destinations (``env.start_box``, ``env.goal_box``) releases each at its own pair of
    :func:`evaluation_pairs` with the seed ``eval.pairs_seed + 1``. With ``copies`` > 1 the
    E episodes are repeated that many times, agent ``c*E + e`` as agent ``e`` (one evaluation
    per policy snapshot: :func:`migration.rollouts.evaluate_snapshots`)."""
    count = cfg.eval.episodes
    has_boxes = cfg.env.start_box is not None or cfg.env.goal_box is not None
    pairs = evaluation_pairs(cfg, flow, count, cfg.eval.pairs_seed + 1) if has_boxes else None
    return _evaluation_env(cfg, flow, count, pairs, copies)


def make_pairs_eval_env(cfg: schema.TrainConfig, flow: Flow) -> MigrationEnv:
    """One agent per held-out origin-destination pair (``eval.pairs`` of them, drawn by
    :func:`evaluation_pairs` with the seed ``eval.pairs_seed``)."""
    count = cfg.eval.pairs
    pairs = evaluation_pairs(cfg, flow, count, cfg.eval.pairs_seed)
    return _evaluation_env(cfg, flow, count, pairs)


def _evaluation_env(
    cfg: schema.TrainConfig,
    flow: Flow,
    count: int,
    pairs: tuple[torch.Tensor, torch.Tensor] | None,
    copies: int = 1,
) -> MigrationEnv:
    task = task_params(cfg.env, random_start_fraction=0.0, release_time_span=0.0)
    if pairs is not None:  # starts and goals [count, 2] each
        pairs = (pairs[0].repeat(copies, 1), pairs[1].repeat(copies, 1))
    return MigrationEnv(
        flow,
        task,
        num_agents=count * copies,
        device=cfg.device,
        seed=cfg.seed,
        release_offsets=evaluation_release_times(cfg, flow, count).repeat(copies),
        release_pairs=pairs,
    )


def pair_boxes(cfg: schema.TrainConfig, flow: Flow) -> tuple[list[float], list[float]]:
    """The boxes ``[x0, y0, x1, y1]`` of origins and destinations: ``env.start_box`` and
    ``env.goal_box``, else the right and the left half of the domain (the paper's)."""
    length, height = flow.length, flow.height
    start_box = cfg.env.start_box or [length / 2, 0.0, length, height]
    goal_box = cfg.env.goal_box or [0.0, 0.0, length / 2, height]
    return list(start_box), list(goal_box)


def evaluation_pairs(
    cfg: schema.TrainConfig, flow: Flow, count: int, seed: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` fixed origin-destination pairs, starts and goals ``[count, 2]``, uniform in
    :func:`pair_boxes`, from a generator of their own seeded with ``seed``: the same pairs for
    every run and training seed, and apart from the draws of training."""
    generator = torch.Generator().manual_seed(seed)
    points = []
    for box in pair_boxes(cfg, flow):
        low, high = torch.tensor(box[:2]), torch.tensor(box[2:])  # [2], [2]
        points.append(low + torch.rand(count, 2, generator=generator) * (high - low))
    return points[0], points[1]


def evaluation_release_times(
    cfg: schema.TrainConfig, flow: Flow, count: int | None = None
) -> torch.Tensor:
    """Flow-time offsets ``[K]`` of the K = ``count`` (default ``eval.episodes``) evaluation
    releases.

    In a flow of finite duration (a recording) they are spread evenly over the part that
    training does not release into, ``[env.release_time_span, duration - t_max]``, where the
    recording is long enough for that, else over all of ``[0, duration - t_max]``; in other flows
    every release is at flow time 0.
    """
    count = cfg.eval.episodes if count is None else count
    duration = getattr(flow, "duration", None)
    if duration is None:
        return torch.zeros(count)
    latest = duration - cfg.env.t_max
    earliest = cfg.env.release_time_span if latest > cfg.env.release_time_span else 0.0
    return torch.linspace(earliest, max(latest, 0.0), count)


def make_networks(cfg: SACConfig, env: MigrationEnv, device: str) -> tuple[Any, Any]:
    """The actor and the Q network, sized for ``env``'s observation and action."""
    actor = make_actor(
        env.observation_size,
        env.action_spec_unbatched,
        cfg.hidden_sizes,
        cfg.activation,
    )
    qvalue = make_qvalue(
        env.observation_size,
        env.action_spec.shape[-1],
        cfg.hidden_sizes,
        cfg.activation,
        cfg.critic_layer_norm,
    )
    return actor.to(device), qvalue.to(device)


def load_policy(cfg: schema.TrainConfig, env: MigrationEnv, path: Path) -> Any:
    """The actor of the checkpoint at ``path``, built for ``cfg`` and sized for ``env``."""
    actor, _ = make_networks(cfg.agent, env, cfg.device)
    load_state(actor, load_checkpoint(path)["actor"], path)
    return actor


def make_replay_buffer(cfg: SACConfig, device: str) -> TensorDictReplayBuffer:
    """Uniform replay, or prioritized with ``cfg.priority_alpha > 0``."""
    sampler = (
        PrioritizedSampler(cfg.buffer_size, cfg.priority_alpha, cfg.priority_beta)
        if cfg.priority_alpha > 0
        else RandomSampler()
    )
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.buffer_size, device=device),
        sampler=sampler,
        batch_size=cfg.batch_size,
    )


def make_multistep(cfg: SACConfig) -> MultiStep | None:
    """n-step targets: MultiStep rewrites "next" n steps ahead and sets steps_to_next_obs, which
    SACLoss's TD(0) estimator reads as gamma ** steps_to_next_obs; None for plain SAC."""
    return MultiStep(cfg.gamma, cfg.n_steps) if cfg.n_steps > 1 else None


def make_collector(
    cfg: schema.TrainConfig, env: MigrationEnv, actor: Any, frames_done: int
) -> Collector:
    """The collector of the frames still to train after ``frames_done``, in whole batches."""
    batch_frames = cfg.env.num_agents * cfg.train.steps_per_batch
    remaining = cfg.train.total_frames - frames_done
    random_frames = max(cfg.train.init_random_frames - frames_done, 0)
    return Collector(
        env,
        actor,
        frames_per_batch=batch_frames,
        total_frames=whole_batches(max(remaining, 1), batch_frames),
        init_random_frames=whole_batches(random_frames, batch_frames),
        device=cfg.device,
        auto_register_policy_transforms=False,
    )


def whole_batches(frames: int, batch_frames: int) -> int:
    """``frames`` rounded up to whole collector batches (the collector rounds so, too)."""
    return -(-frames // batch_frames) * batch_frames
