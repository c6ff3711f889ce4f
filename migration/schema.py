"""Typed config schemas (Hydra ConfigStore) and the checks run before any work starts.

OmegaConf rejects a value of the wrong type when Hydra composes the config; :func:`typed_config`
refuses a key that no schema has; :func:`validate` then checks every range (and that every
number is finite) and raises :class:`ConfigError` with a one-line message naming the field, the
value and what is allowed. Each flow's schema lives beside the flow and is registered through its
case (:mod:`migration.cases`); the agent's beside the agent (:mod:`migration.agents.sac`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from migration import machine
from migration.agents.sac import SACConfig
from migration.cases import cases, register_flows
from migration.checks import MAX_SEED, ConfigError, require, require_finite
from migration.envs import TaskParams
from migration.envs.kinematics import SCHEMES
from migration.flows.lbm.rb_schema import check_device
from migration.sizes import (
    collector_batch_bytes,
    episode_steps,
    evaluation_bytes,
    replay_buffer_bytes,
    snapshots_bytes,
    snapshots_per_evaluation,
    update_bytes,
    updates_per_evaluation,
)
from migration.splits import has_pairs, is_recorded, max_test_episodes

# Sizes of what a training allocates, bounded before any work (validate: memory_check).
MAX_EPISODE_STEPS = 100_000  # t_max / dt: the steps of an evaluation episode, all held at once
MAX_STEPS_PER_BATCH = 1_000_000  # batched env steps of one collector batch
MAX_SNAPSHOTS = 10_000  # policies evaluated in one rollout (train.eval_snapshot_every)
MAX_SUBSTEPS = 1000  # integration steps in one decision interval (env.substeps)


# --------------------------------------------------------------------------------- task
@dataclass
class EnvConfig(TaskParams):
    """The migration task (:class:`migration.envs.TaskParams`, paper Sec. II) for training."""

    num_agents: int = 128  # agents stepped together in one batched environment
    start: list[float] = field(default_factory=lambda: [2.0, 1.0])  # lists, as OmegaConf wants
    goal: list[float] = field(default_factory=lambda: [0.25, 0.8])
    random_start_fraction: float = 0.75  # exploring starts; evaluation always uses 0
    random_start_time: float = 0.5  # ... at t ~ U[0, 0.5 t_max): one gyre period at t_max 20
    time_bonus: float = 2.0  # epsilon of eq. 5 (the paper leaves it unstated; docs/choices.md)
    # random origins and destinations (TaskParams): [x0, y0, x1, y1], drawn at every release
    start_box: list[float] | None = None
    goal_box: list[float] | None = None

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
        for name in ("start_box", "goal_box"):
            box = getattr(self, name)
            if box is not None:
                check_box(list(box), domain, f"{prefix}.{name}")
        require(
            self.goal_box is None or self.observe_goal,
            f"{prefix}.observe_goal",
            self.observe_goal,
            f"true with {prefix}.goal_box: a policy must see a goal that changes",
        )
        require(self.propel_max > 0, f"{prefix}.propel_max", self.propel_max, "> 0")
        require(self.dt > 0, f"{prefix}.dt", self.dt, "> 0")
        require(self.t_max > self.dt, f"{prefix}.t_max", self.t_max, f"> dt={self.dt}")
        require(
            self.t_max / self.dt <= MAX_EPISODE_STEPS,
            f"{prefix}.dt",
            self.dt,
            f">= t_max / {MAX_EPISODE_STEPS:.0e} = {self.t_max / MAX_EPISODE_STEPS:.3g}: at most "
            f"{MAX_EPISODE_STEPS:.0e} steps an episode (an evaluation holds them all)",
        )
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
        require(
            self.release_time_span >= 0,
            f"{prefix}.release_time_span",
            self.release_time_span,
            ">= 0 (flow time units)",
        )
        require(
            self.integrator in SCHEMES,
            f"{prefix}.integrator",
            self.integrator,
            f"one of {sorted(SCHEMES)}",
        )
        require(
            isinstance(self.substeps, int) and 1 <= self.substeps <= MAX_SUBSTEPS,
            f"{prefix}.substeps",
            self.substeps,
            f"a whole number of steps in each env.dt, 1..{MAX_SUBSTEPS}",
        )


def check_box(box: list[float], domain: tuple[float, float], key: str) -> None:
    """A box ``[x0, y0, x1, y1]`` with ``x0 < x1``, ``y0 < y1``, inside the domain."""
    length, height = domain
    require(len(box) == 4, key, box, "a list [x0, y0, x1, y1]")
    x0, y0, x1, y1 = box
    require(x0 < x1 and y0 < y1, key, box, "x0 < x1 and y0 < y1")
    require(
        0 <= x0 < x1 <= length and 0 <= y0 < y1 <= height,
        key,
        box,
        f"inside the domain [0, {length}] x [0, {height}]",
    )


# --------------------------------------------------------------------------------- run
@dataclass
class TrainLoopConfig:
    total_frames: int = 600_000  # environment frames (agent steps, summed over agents)
    steps_per_batch: int = 10  # batched env steps per collector batch (frames = this x agents)
    init_random_frames: int = 10_000  # uniformly random actions before learning starts
    # deterministic evaluation from env.start, and best.pt (the double gyre sets 5120: every 4
    # batches)
    eval_every_frames: int = 10_000
    # > 0: each evaluation also evaluates the policy as it was after every multiple of this many
    # updates since the evaluation before, all in one batched rollout (evaluations.csv gets a row
    # for each); training is left as it is (docs/choices.md). 0: the policy at the evaluation
    # alone
    eval_snapshot_every: int = 0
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
            self.steps_per_batch <= MAX_STEPS_PER_BATCH,
            f"{prefix}.steps_per_batch",
            self.steps_per_batch,
            f"1..{MAX_STEPS_PER_BATCH:.0e}",
        )
        require(
            self.init_random_frames >= 0,
            f"{prefix}.init_random_frames",
            self.init_random_frames,
            ">= 0",
        )
        require(
            self.eval_snapshot_every >= 0,
            f"{prefix}.eval_snapshot_every",
            self.eval_snapshot_every,
            ">= 0 (0: no snapshots)",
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
    min_success_rate: float = 1.0  # share of the evaluation's releases that must arrive
    # The energy ratio compared is the median over the releases that arrived.

    def check(self, dt: float, prefix: str = "solved") -> None:
        """Refuse a bar no evaluation can meet (``dt``: the episode's time step, ``env.dt``,
        the earliest an agent can arrive), or one outside the range of its metric."""
        require(
            self.max_energy_ratio > 0,
            f"{prefix}.max_energy_ratio",
            self.max_energy_ratio,
            "> 0 (every propelled agent spends some energy)",
        )
        require(
            -1 <= self.min_angle_correlation < 1,
            f"{prefix}.min_angle_correlation",
            self.min_angle_correlation,
            "-1 <= correlation < 1",
        )
        require(
            self.max_arrival_time >= dt,
            f"{prefix}.max_arrival_time",
            self.max_arrival_time,
            f">= env.dt={dt:g}, the earliest an agent can arrive",
        )
        require(
            0 < self.min_success_rate <= 1,
            f"{prefix}.min_success_rate",
            self.min_success_rate,
            "0 < share <= 1",
        )


@dataclass
class EvalConfig:
    """The validation and test sets of the task (:mod:`migration.splits`): the periodic
    evaluations choose best.pt and solved.pt on the validation set alone; the final evaluation
    reads the test set, once."""

    # validation: episodes of each periodic evaluation (the paper's start and perturbed starts;
    # in a recorded flow, releases after the training span; with env.start_box / goal_box,
    # origin-destination pairs drawn with the seed pairs_seed + 1)
    validation_episodes: int = 32
    validation_seed: int = 1  # of the perturbed starts
    # test: the paper's start and test_episodes - 1 perturbed starts of test_seed; in a recorded
    # flow, test_episodes releases at least t_max apart over the recording of test_flow_seed
    test_episodes: int = 101
    test_seed: int = 2
    start_square: float = 0.05  # side of the square at env.start the perturbed starts fill
    test_phases: int = 32  # also reported: releases from env.start over one period of the flow
    test_flow_seed: int | None = None  # flow.seed of the test realisation (a recorded flow)
    figures: bool = True
    # > 0: the test set is this many held-out origin-destination pairs, drawn with the seed
    # pairs_seed from env.start_box and env.goal_box (default: the right and left halves of the
    # domain, as the paper's 100 experiments), into pairs.csv and Fig-traj_and_ecompare
    pairs: int = 0
    pairs_seed: int = 0

    def check(self, prefix: str = "eval") -> None:
        for name in ("validation_episodes", "test_episodes"):
            value = getattr(self, name)
            require(1 <= value <= 10_000, f"{prefix}.{name}", value, "1..10000")
        require(
            0 <= self.test_phases <= 10_000, f"{prefix}.test_phases", self.test_phases, "0..10000"
        )
        require(0 <= self.pairs <= 10_000, f"{prefix}.pairs", self.pairs, "0..10000")
        for name in ("validation_seed", "test_seed", "pairs_seed"):
            value = getattr(self, name)
            require(0 <= value < MAX_SEED, f"{prefix}.{name}", value, "0..2**63 - 2")
        require(
            self.test_seed != self.validation_seed,
            f"{prefix}.test_seed",
            self.test_seed,
            f"another seed than {prefix}.validation_seed={self.validation_seed}: the test starts "
            "must not be the validation starts",
        )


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
    # in a sweep (-m) run again into its own hydra.sweep.dir: a job whose folder holds a
    # finished run keeps it, one holding a checkpoint continues it, the others start
    resume_jobs: bool = False
    debug: bool = False  # show tracebacks of config errors


# Agent presets by name (conf/agent/<name>.yaml); each stores its own name in the run's config.
AGENTS: dict[str, type] = {"sac": SACConfig, "sac_paper": SACConfig}


def flow_schemas() -> dict[str, type]:
    """The config schema of each trainable flow, by name (:mod:`migration.cases`)."""
    return {name: case.schema for name, case in cases().items()}


def run_dir(resume: str | None, fresh: str) -> str:
    """Hydra's run folder: the folder being resumed (which must exist), else a fresh one."""
    if not resume:
        return fresh
    require(Path(resume).is_dir(), "resume", resume, "an existing training run folder")
    return resume


def register() -> None:
    """Put the schemas into Hydra's ConfigStore (the yaml files in conf/ extend them).

    Each trainable flow is the option ``flow=<name>`` (:func:`migration.cases.register_flows`).
    """
    # conf/train.yaml: a resumed run writes into its own folder, its Hydra files aside.
    OmegaConf.register_new_resolver("run_dir", run_dir, replace=True)
    OmegaConf.register_new_resolver("threads_per_job", machine.threads_per_job, replace=True)
    # Hydra's files of a fresh start in .hydra/, of each resumed start in a folder of its own
    OmegaConf.register_new_resolver(
        "hydra_subdir",
        lambda resume, stamp: f".hydra/resumed/{stamp}" if resume else ".hydra",
        replace=True,
    )
    store = ConfigStore.instance()
    store.store(name="train_schema", node=TrainConfig)
    store.store(group="agent", name="sac_schema", node=SACConfig)
    register_flows()


def typed_config(raw: DictConfig) -> TrainConfig:
    """The :class:`TrainConfig` of a composed or stored config; a key no schema has, a value of
    the wrong type and a missing (or deleted, ``~flow``) flow or agent are refused with a
    one-line :class:`ConfigError`."""
    flows = flow_schemas()
    for group, options in (("flow", flows), ("agent", AGENTS)):
        node = None if OmegaConf.is_missing(raw, group) else raw.get(group)
        require(
            isinstance(node, DictConfig),
            group,
            node,
            f"one of {sorted(options)} as {group}=<name>: the group is missing (deleted with "
            f"~{group}, or never given)",
        )
        name = None if OmegaConf.is_missing(node, "name") else node.get("name")
        require(isinstance(name, str), f"{group}.name", name, f"one of {sorted(options)}")
    try:
        raw = OmegaConf.create(OmegaConf.to_container(raw, resolve=True))  # plain: no schema yet
    except OmegaConfBaseException as error:
        raise ConfigError(_omegaconf_refusal(error)) from None
    stored_eval = raw.get("eval")
    if isinstance(stored_eval, DictConfig) and "episodes" in stored_eval:
        # a run from before the validation and test sets: its evaluations were validation's,
        # and its test set is the one its flow's case defines now
        stored_eval["validation_episodes"] = stored_eval.pop("episodes")
        case = cases().get(raw.flow.name)
        for key, value in (case.defaults.get("eval", {}) if case else {}).items():
            stored_eval.setdefault(key, value)
    require(raw.flow.name in flows, "flow", raw.flow.name, f"one of {sorted(flows)}")
    require(raw.agent.name in AGENTS, "agent", raw.agent.name, f"one of {sorted(AGENTS)}")
    base = TrainConfig(flow=flows[raw.flow.name](), agent=AGENTS[raw.agent.name]())
    try:
        merged = OmegaConf.merge(OmegaConf.structured(base), raw)
        return OmegaConf.to_object(merged)
    except ConfigKeyError as error:
        key = error.full_key or getattr(error, "key", "?")
        raise ConfigError(f"{key} is not allowed: not a field of the training config") from None
    except OmegaConfBaseException as error:
        raise ConfigError(_omegaconf_refusal(error)) from None


def _omegaconf_refusal(error: OmegaConfBaseException) -> str:
    """OmegaConf's refusal of a value (a wrong type, a missing value) as one line naming it."""
    key = getattr(error, "full_key", None) or "config"
    reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return f"{key}={getattr(error, 'value', None)!r} is not allowed: {reason}"


def validate(cfg: TrainConfig, training: bool = True) -> None:
    """Check every range of a train config; raise :class:`ConfigError` on the first. With
    ``training`` false (a run's stored config read to evaluate it), what only training needs of
    the machine, a C++ compiler for ``agent.compile``, is not asked for."""
    flows = flow_schemas()
    require(cfg.flow.name in flows, "flow", cfg.flow.name, f"one of {sorted(flows)}")
    require(cfg.agent.name in AGENTS, "agent", cfg.agent.name, f"one of {sorted(AGENTS)}")
    validate_task(cfg)
    cfg.agent.check()
    cfg.train.check()
    cfg.eval.check()
    require(
        cfg.eval.pairs == 0 or cfg.env.observe_goal,
        "eval.pairs",
        cfg.eval.pairs,
        "0: the policy does not observe its goal (env.observe_goal false)",
    )
    check_episode_sets(cfg)
    cfg.solved.check(cfg.env.dt)
    require(0 <= cfg.seed <= MAX_SEED, "seed", cfg.seed, "0 <= seed <= 2**63 - 1")
    check_device(cfg.device, "device")  # as the solver's (flow.device)
    if training and cfg.device == "cpu" and cfg.agent.compile:
        require(
            machine.cpp_compiler_found(),
            "agent.compile",
            True,
            "a C++ compiler, which torch.compile on the CPU needs: none found (g++, or $CXX); "
            "train with agent.compile=false",
        )
    check_memory(cfg)


def validate_task(cfg: TrainConfig) -> None:
    """The checks of what the environment reads (every number finite, the flow, the task, the
    temperature observed, the training releases inside a recording): all that a
    :mod:`migration.gym_env` environment needs of a config."""
    require_finite(cfg)
    cfg.flow.check()
    cfg.env.check(cfg.flow.domain)
    require(
        not cfg.env.observe_temperature or cfg.flow.has_temperature,
        "env.observe_temperature",
        True,
        f"false: the {cfg.flow.name} flow has no temperature field",
    )
    if is_recorded(cfg):
        latest = cfg.flow.time_span - cfg.env.t_max
        require(
            cfg.env.release_time_span <= latest,
            "env.release_time_span",
            cfg.env.release_time_span,
            f"<= {latest:.6g}: the flow's {cfg.flow.time_span:.6g} time units less env.t_max",
        )


def check_episode_sets(cfg: TrainConfig) -> None:
    """Refuse validation and test sets (:mod:`migration.splits`) that would overlap each other or
    training, or hold copies of one deterministic episode counted as many."""
    length, height = cfg.flow.domain
    side = cfg.eval.start_square
    require(
        0 <= side <= min(length, height),
        "eval.start_square",
        side,
        f"0 <= side <= {min(length, height):g} (the domain's smaller side)",
    )
    if has_pairs(cfg):
        require(
            cfg.eval.pairs > 0,
            "eval.pairs",
            cfg.eval.pairs,
            ">= 1 with env.start_box or env.goal_box: held-out origin-destination pairs are "
            "the test set of a task that draws them",
        )
    elif is_recorded(cfg):
        span, t_max, duration = cfg.env.release_time_span, cfg.env.t_max, cfg.flow.time_span
        require(
            span <= duration - 2 * t_max,
            "env.release_time_span",
            span,
            f"<= {duration - 2 * t_max:.6g}: the flow's {duration:.6g} time units less twice "
            "env.t_max, so that the validation releases, after the flow time training reads, "
            "end inside the recording",
        )
        most = max_test_episodes(cfg)
        require(
            cfg.eval.test_episodes <= most,
            "eval.test_episodes",
            cfg.eval.test_episodes,
            f"1..{most}: test releases env.t_max={t_max:g} or more apart in a recording of "
            f"{duration:.6g} time units, so that no two read the same flow time",
        )
        require(
            cfg.eval.test_flow_seed is not None and cfg.eval.test_flow_seed != cfg.flow.seed,
            "eval.test_flow_seed",
            cfg.eval.test_flow_seed,
            f"a seed other than flow.seed={cfg.flow.seed}: the test set is a second recording, "
            "another realisation of the flow",
        )
    else:
        for name in ("validation_episodes", "test_episodes"):
            count = getattr(cfg.eval, name)
            require(
                count == 1 or side > 0,
                f"eval.{name}",
                count,
                "1 with eval.start_square=0: every episode would start at env.start at flow "
                "time 0, copies of one deterministic episode counted as many",
            )
    if cfg.eval.test_flow_seed is not None:
        require(
            hasattr(cfg.flow, "seed") and cfg.eval.test_flow_seed != cfg.flow.seed,
            "eval.test_flow_seed",
            cfg.eval.test_flow_seed,
            f"null in this {cfg.flow.name} flow (it has no seed), or one other than flow.seed"
            if not hasattr(cfg.flow, "seed")
            else f"a seed other than flow.seed={cfg.flow.seed}",
        )


def check_memory(cfg: TrainConfig) -> None:
    """Refuse a training whose allocations would not fit in this machine's memory, naming the
    field that sizes the one that does not: the replay buffer alone, then with it the collector
    batch, the evaluation's rollout (with its policy snapshots, at most :data:`MAX_SNAPSHOTS`)
    and one update's activations (:mod:`migration.sizes`)."""
    have = machine.physical_memory_bytes()
    need = replay_buffer_bytes(cfg)
    require(
        need <= 0.8 * have,
        "agent.buffer_size",
        cfg.agent.buffer_size,
        f"a buffer that fits in memory: {need / 2**30:.3g} GiB asked, {have / 2**30:.3g} GiB here",
    )

    def fits(part: int, key: str, value: Any, what: str) -> None:
        nonlocal need
        need += part
        require(
            need <= 0.8 * have,
            key,
            value,
            f"{what} that fits in memory beside the replay buffer: {need / 2**30:.3g} GiB "
            f"asked, {have / 2**30:.3g} GiB here",
        )

    batch_frames = cfg.env.num_agents * cfg.train.steps_per_batch
    fits(
        collector_batch_bytes(cfg),
        "train.steps_per_batch",
        cfg.train.steps_per_batch,
        f"a collector batch (env.num_agents x train.steps_per_batch = {batch_frames:.3g} frames)",
    )
    snapshots, updates = snapshots_per_evaluation(cfg), updates_per_evaluation(cfg)
    require(
        snapshots <= MAX_SNAPSHOTS,
        "train.eval_snapshot_every",
        cfg.train.eval_snapshot_every,
        f"0 or >= {math.ceil(updates / (MAX_SNAPSHOTS - 1))}: at most {MAX_SNAPSHOTS} policies "
        f"in one evaluation, {updates:.6g} updates apart (train.eval_every_frames x "
        "agent.updates_per_frame)",
    )
    episodes, every = cfg.eval.validation_episodes, cfg.train.eval_snapshot_every
    key, value = ("eval.validation_episodes", episodes) if episodes >= snapshots else (
        "train.eval_snapshot_every", every
    )  # fmt: skip
    fits(
        evaluation_bytes(cfg, episodes * snapshots) + snapshots_bytes(cfg),
        key,
        value,
        f"an evaluation of eval.validation_episodes={episodes} x {snapshots} policies "
        f"(train.eval_snapshot_every={every}) of {episode_steps(cfg)} steps",
    )
    tests = ("eval.pairs", cfg.eval.pairs) if cfg.eval.pairs else (
        "eval.test_episodes", cfg.eval.test_episodes
    )  # fmt: skip
    fits(
        evaluation_bytes(cfg, max(tests[1], cfg.eval.test_phases)),
        *tests,
        f"a test evaluation of {tests[0]}={tests[1]} of {episode_steps(cfg)} steps",
    )
    fits(update_bytes(cfg), "agent.batch_size", cfg.agent.batch_size, "an update's batch")
