"""Typed config schemas (Hydra ConfigStore) and the range checks run before any work starts.

OmegaConf rejects a value of the wrong type when Hydra composes the config; :func:`validate`
then checks every range and raises :class:`ConfigError` with a one-line message naming the field,
the value and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from migration.checks import require
from migration.envs import TaskParams
from migration.flows.lbm.rb_schema import RayleighBenardConfig


# --------------------------------------------------------------------------------- flows
@dataclass
class DoubleGyreConfig:
    """Double gyre, paper eqs. 6-8 (Shadden et al. 2005 defaults)."""

    name: str = "double_gyre"
    A: float = 0.1  # velocity amplitude; paper sweeps 0.01 <= A <= 1
    eps: float = 0.25  # oscillation amplitude of the separatrix; paper sweeps 0.025 <= eps <= 2.5
    omega: float = 2 * math.pi / 10  # angular frequency; paper sweeps 0.2pi/10 <= omega <= 2pi

    def check(self, prefix: str = "flow") -> None:
        require(0 < self.A <= 10, f"{prefix}.A", self.A, "0 < A <= 10")
        require(0 <= self.eps <= 10, f"{prefix}.eps", self.eps, "0 <= eps <= 10")
        require(0 <= self.omega <= 100, f"{prefix}.omega", self.omega, "0 <= omega <= 100")


# --------------------------------------------------------------------------------- task
@dataclass
class EnvConfig(TaskParams):
    """The migration task (:class:`migration.envs.TaskParams`, paper Sec. II) for training."""

    num_agents: int = 128  # agents stepped together in one batched environment
    start: list[float] = field(default_factory=lambda: [2.0, 1.0])  # lists, as OmegaConf wants
    goal: list[float] = field(default_factory=lambda: [0.25, 0.8])
    random_start_fraction: float = 0.75  # exploring starts; evaluation always uses 0
    random_start_time: float = 0.5  # ... at t ~ U[0, 0.5 t_max): one gyre period at t_max 20
    time_bonus: float = 2.0  # epsilon of eq. 5 (the paper leaves it unstated; README, Choices)

    def check(self, domain: tuple[float, float], prefix: str = "env") -> None:
        length, height = domain
        require(1 <= self.num_agents <= 100_000, f"{prefix}.num_agents", self.num_agents, "1..1e5")
        for name in ("start", "goal"):
            point = list(getattr(self, name))
            require(len(point) == 2, f"{prefix}.{name}", point, "a list [x, y]")
            x, y = point
            require(
                0 <= x <= length and 0 <= y <= height,
                f"{prefix}.{name}",
                point,
                f"inside the domain [0, {length}] x [0, {height}]",
            )
        gap = math.dist(self.start, self.goal)
        require(
            gap > self.arrival_radius,
            f"{prefix}.goal",
            list(self.goal),
            f"farther than arrival_radius={self.arrival_radius} from start={list(self.start)}",
        )
        require(self.propel_max > 0, f"{prefix}.propel_max", self.propel_max, "> 0")
        require(self.dt > 0, f"{prefix}.dt", self.dt, "> 0")
        require(self.t_max > self.dt, f"{prefix}.t_max", self.t_max, f"> dt={self.dt}")
        require(self.time_bonus >= 0, f"{prefix}.time_bonus", self.time_bonus, ">= 0")
        require(
            0 < self.arrival_radius < min(length, height),
            f"{prefix}.arrival_radius",
            self.arrival_radius,
            f"0 < delta_0 < {min(length, height)}",
        )
        require(
            0 <= self.random_start_fraction <= 1,
            f"{prefix}.random_start_fraction",
            self.random_start_fraction,
            "0 <= fraction <= 1",
        )
        require(
            0 <= self.random_start_time < 1,
            f"{prefix}.random_start_time",
            self.random_start_time,
            "0 <= fraction of t_max < 1",
        )


# --------------------------------------------------------------------------------- agent
@dataclass
class SACConfig:
    """Soft Actor-Critic (Haarnoja et al. 2018) through TorchRL's SACLoss."""

    name: str = "sac"
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])  # ReLU MLP, actor and Q
    lr: float = 3e-4  # Adam, actor, critics and alpha
    lr_final: float | None = None  # if set, lr falls to this along a cosine over train.total_frames
    gamma: float = 0.99
    tau: float = 0.005  # soft target update rate
    batch_size: int = 256
    buffer_size: int = 1_000_000
    alpha_init: float = 1.0
    max_alpha: float | None = None  # cap on the automatically tuned entropy coefficient
    target_entropy: float = -2.0  # -(action dim)
    loss_function: str = "l2"  # critic loss: l2 or smooth_l1
    updates_per_frame: float = 1.0  # gradient updates per environment frame (agent step)
    n_steps: int = 1  # n-step TD targets (TorchRL's MultiStep); 1 is plain SAC
    # The TD target stops at a timeout as at any other end: time is in the observation, so
    # t = t_max is a terminal state of the task (Pardo et al. 2018), not a cut-off to bootstrap.
    timeout_is_terminal: bool = True

    def check(self, prefix: str = "agent") -> None:
        sizes = list(self.hidden_sizes)
        require(
            len(sizes) >= 1 and all(1 <= h <= 4096 for h in sizes),
            f"{prefix}.hidden_sizes",
            sizes,
            "one or more layer widths in 1..4096",
        )
        require(0 < self.lr < 1, f"{prefix}.lr", self.lr, "0 < lr < 1")
        require(
            self.lr_final is None or 0 < self.lr_final <= self.lr,
            f"{prefix}.lr_final",
            self.lr_final,
            f"null or 0 < lr_final <= lr={self.lr}",
        )
        require(0 < self.gamma < 1, f"{prefix}.gamma", self.gamma, "0 < gamma < 1")
        require(0 < self.tau <= 1, f"{prefix}.tau", self.tau, "0 < tau <= 1")
        require(self.batch_size >= 1, f"{prefix}.batch_size", self.batch_size, ">= 1")
        require(
            self.buffer_size >= self.batch_size,
            f"{prefix}.buffer_size",
            self.buffer_size,
            f">= batch_size={self.batch_size}",
        )
        require(self.alpha_init > 0, f"{prefix}.alpha_init", self.alpha_init, "> 0")
        require(
            self.max_alpha is None or self.max_alpha >= self.alpha_init,
            f"{prefix}.max_alpha",
            self.max_alpha,
            f"null or >= alpha_init={self.alpha_init}",
        )
        require(
            self.loss_function in ("l2", "smooth_l1"),
            f"{prefix}.loss_function",
            self.loss_function,
            "l2 or smooth_l1",
        )
        require(
            0 < self.updates_per_frame <= 64,
            f"{prefix}.updates_per_frame",
            self.updates_per_frame,
            "0 < updates_per_frame <= 64",
        )
        require(1 <= self.n_steps <= 100, f"{prefix}.n_steps", self.n_steps, "1..100")


# --------------------------------------------------------------------------------- run
@dataclass
class TrainLoopConfig:
    total_frames: int = 600_000  # environment frames (agent steps, summed over agents)
    steps_per_batch: int = 10  # batched env steps per collector batch (frames = this x agents)
    init_random_frames: int = 10_000  # uniformly random actions before learning starts
    eval_every_frames: int = 10_000  # deterministic evaluation from env.start, and best.pt
    checkpoint_every_frames: int = 20_000  # last.pt
    # stop at the first evaluation that meets `solved` and evaluate that policy (solved.pt);
    # otherwise train to total_frames and evaluate best.pt, the best evaluation return
    stop_when_solved: bool = True
    threads: int = 2  # torch intra-op threads

    def check(self, prefix: str = "train") -> None:
        for name in ("total_frames", "steps_per_batch", "eval_every_frames"):
            value = getattr(self, name)
            require(value >= 1, f"{prefix}.{name}", value, ">= 1")
        require(
            self.init_random_frames >= 0,
            f"{prefix}.init_random_frames",
            self.init_random_frames,
            ">= 0",
        )
        require(
            self.checkpoint_every_frames >= 1,
            f"{prefix}.checkpoint_every_frames",
            self.checkpoint_every_frames,
            ">= 1",
        )
        require(1 <= self.threads <= 1024, f"{prefix}.threads", self.threads, "1..1024")


@dataclass
class SolvedConfig:
    """The bar an evaluation must meet to count as solved (issue acceptance, paper Sec. III)."""

    max_energy_ratio: float = 0.2  # paper: under one fifth of the naive agent's energy
    min_angle_correlation: float = 0.5  # paper: 0.60
    max_arrival_time: float = 13.0  # an early arrival, not a slow drift (paper: about 10)


@dataclass
class EvalConfig:
    episodes: int = 1  # deterministic rollouts from env.start (the double gyre is deterministic)
    figures: bool = True

    def check(self, prefix: str = "eval") -> None:
        require(1 <= self.episodes <= 10_000, f"{prefix}.episodes", self.episodes, "1..10000")


@dataclass
class TrainConfig:
    flow: Any = MISSING
    agent: Any = MISSING
    env: EnvConfig = field(default_factory=EnvConfig)
    train: TrainLoopConfig = field(default_factory=TrainLoopConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    solved: SolvedConfig = field(default_factory=SolvedConfig)
    seed: int = 0
    device: str = "cpu"
    resume: str | None = None  # a run folder to continue from its last checkpoint
    debug: bool = False  # show tracebacks of config errors


FLOWS: dict[str, type] = {"double_gyre": DoubleGyreConfig}
AGENTS: dict[str, type] = {"sac": SACConfig}


def run_dir(resume: str | None, fresh: str) -> str:
    """Hydra's run folder: the folder being resumed (which must exist), else a fresh one."""
    if not resume:
        return fresh
    require(Path(resume).is_dir(), "resume", resume, "an existing training run folder")
    return resume


def register() -> None:
    """Put the schemas into Hydra's ConfigStore (the yaml files in conf/ extend them)."""
    # conf/train.yaml: a resumed run writes into its own folder, its Hydra files aside.
    OmegaConf.register_new_resolver("run_dir", run_dir, replace=True)
    OmegaConf.register_new_resolver(
        "hydra_subdir", lambda resume: ".hydra/resumed" if resume else ".hydra", replace=True
    )
    store = ConfigStore.instance()
    store.store(name="train_schema", node=TrainConfig)
    store.store(group="flow", name="double_gyre_schema", node=DoubleGyreConfig)
    store.store(group="agent", name="sac_schema", node=SACConfig)
    # known to the flow group so that flow=rayleigh_benard composes and is refused by name
    store.store(group="flow", name="rayleigh_benard_schema", node=RayleighBenardConfig)


def flow_domain(flow_cfg: Any) -> tuple[float, float]:
    from migration.flows import make_flow

    flow = make_flow(flow_cfg)
    return flow.length, flow.height


def validate(cfg: Any) -> None:
    """Check every range of a composed train config; raise :class:`ConfigError` on the first."""
    require(cfg.flow.name in FLOWS, "flow", cfg.flow.name, f"one of {sorted(FLOWS)}")
    require(cfg.agent.name in AGENTS, "agent", cfg.agent.name, f"one of {sorted(AGENTS)}")
    cfg.flow.check()
    cfg.agent.check()
    cfg.env.check(flow_domain(cfg.flow))
    cfg.train.check()
    cfg.eval.check()
    require(
        cfg.device == "cpu" or cfg.device.startswith("cuda"),
        "device",
        cfg.device,
        "'cpu' or 'cuda[:N]'",
    )
