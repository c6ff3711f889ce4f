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

from migration import schema, splits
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


def make_validation_env(cfg: schema.TrainConfig, flow: Flow, copies: int = 1) -> MigrationEnv:
    """The validation set's episodes (:func:`migration.splits.validation_set`), one agent
    each: the periodic evaluations of training. With ``copies`` > 1 the E episodes are repeated
    that many times, agent ``c*E + e`` as agent ``e`` (one evaluation per policy snapshot:
    :func:`migration.rollouts.evaluate_snapshots`)."""
    return make_set_env(cfg, flow, splits.validation_set(cfg, flow_domain(flow)), copies)


def make_test_envs(cfg: schema.TrainConfig) -> dict[str, MigrationEnv]:
    """The test set's episodes, by set name (:func:`migration.splits.test_sets`), in the test
    flow (:func:`migration.splits.test_flow_config`: for a recorded flow another recording,
    found or produced here); read by the final evaluation only."""
    flow = make_flow(splits.test_flow_config(cfg))
    sets = splits.test_sets(cfg, flow_domain(flow), flow.period)
    return {episodes.name: make_set_env(cfg, flow, episodes) for episodes in sets}


def make_start_env(cfg: schema.TrainConfig, flow: Flow) -> MigrationEnv:
    """One agent released at ``env.start`` heading for ``env.goal`` at flow time 0."""
    return make_set_env(cfg, flow, splits.EpisodeSet("start", torch.zeros(1)))


def make_set_env(
    cfg: schema.TrainConfig, flow: Flow, episodes: splits.EpisodeSet, copies: int = 1
) -> MigrationEnv:
    """One agent per episode of ``episodes`` (repeated ``copies`` times), with no exploring
    starts: each released at its own start, goal and flow time, in a replica of ``flow``
    (:meth:`Flow.replica`: a live flow's evaluation rides a solver of its own)."""
    task = task_params(cfg.env, random_start_fraction=0.0, release_time_span=0.0)
    count = len(episodes)
    pairs = None
    if episodes.starts is not None or episodes.goals is not None:
        starts = episodes.starts if episodes.starts is not None else torch.tensor(task.start)
        goals = episodes.goals if episodes.goals is not None else torch.tensor(task.goal)
        pairs = (  # starts and goals [count * copies, 2]
            starts.expand(count, 2).repeat(copies, 1),
            goals.expand(count, 2).repeat(copies, 1),
        )
    return MigrationEnv(
        flow.replica(),
        task,
        num_agents=count * copies,
        device=cfg.device,
        seed=cfg.seed,
        release_offsets=episodes.release_times.repeat(copies),
        release_pairs=pairs,
    )


def flow_domain(flow: Flow) -> tuple[float, float]:
    """The flow's domain ``(length, height)``."""
    return (flow.length, flow.height)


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
