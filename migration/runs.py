"""A training run folder: its typed config, its task, its networks."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from migration import schema
from migration.agents.sac import make_actor, make_qvalue
from migration.checkpoint import load_checkpoint
from migration.envs import MigrationEnv, TaskParams
from migration.flows import Flow, make_flow


def task_params(env_cfg: schema.EnvConfig, **overrides: Any) -> TaskParams:
    """The environment's task from the ``env`` config node (``num_agents`` aside)."""
    values = {f.name: getattr(env_cfg, f.name) for f in fields(TaskParams)}
    values.update(start=tuple(env_cfg.start), goal=tuple(env_cfg.goal), **overrides)
    return TaskParams(**values)


def make_agent(cfg: schema.TrainConfig, env: MigrationEnv):
    actor = make_actor(env.observation_size, env.action_spec_unbatched, cfg.agent.hidden_sizes)
    qvalue = make_qvalue(env.observation_size, env.action_spec.shape[-1], cfg.agent.hidden_sizes)
    return actor.to(env.device), qvalue.to(env.device)


def load_config(run_dir: Path) -> schema.TrainConfig:
    """The typed config a run folder was trained with (``.hydra/config.yaml``)."""
    path = Path(run_dir) / ".hydra" / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a training run folder: no {path}")
    raw = OmegaConf.load(path)
    base = schema.TrainConfig(
        flow=schema.FLOWS[raw.flow.name](), agent=schema.AGENTS[raw.agent.name]()
    )
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(base), raw))


def load_run(run_dir: Path, checkpoint: str = "best.pt") -> tuple[schema.TrainConfig, Flow, Any]:
    """Config, flow and trained actor of a run folder."""
    cfg = load_config(run_dir)
    flow = make_flow(cfg.flow)
    probe = MigrationEnv(flow, task_params(cfg.env), num_agents=1, device=cfg.device)
    actor, _ = make_agent(cfg, probe)
    actor.load_state_dict(load_checkpoint(Path(run_dir) / "checkpoints" / checkpoint)["actor"])
    return cfg, flow, actor
