"""Every range check of the configs at its boundary.

The last allowed value passes :func:`migration.schema.validate` (training) or
:func:`migration.flows.lbm.rb_schema.validate` (the solver); the first refused value raises a
:class:`ConfigError` whose message begins with the field's name. Floats step across a boundary
by one ulp (``math.nextafter``), integers by one.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from migration.agents.sac import SACConfig
from migration.checks import ConfigError
from migration.flows.double_gyre import DoubleGyreConfig
from migration.flows.lbm import rb_schema
from migration.flows.lbm.rb_schema import RayleighBenardConfig
from migration.schema import TrainConfig, validate

INF, NAN = math.inf, math.nan


def above(x: float) -> float:
    return math.nextafter(x, INF)


def below(x: float) -> float:
    return math.nextafter(x, -INF)


@dataclass
class Boundary:
    """``allowed`` is the last value of ``key`` that passes, ``refused`` the first that fails,
    both with the other fields at their defaults except for ``context``."""

    key: str
    allowed: Any
    refused: Any
    context: dict[str, Any] = field(default_factory=dict)
    names: str | None = None  # the field the refusal names, if not ``key``


def describe(key: str, value: Any, context: dict[str, Any]) -> str:
    text = f"{key}={getattr(value, 'name', value)!r}"  # a flow config by its name
    return text + "".join(f" ({k}={v!r})" for k, v in context.items())


def set_key(cfg: Any, key: str, value: Any) -> None:
    *sections, name = key.split(".")
    for section in sections:
        cfg = getattr(cfg, section)
    setattr(cfg, name, value)


def configure(make: Any, overrides: dict[str, Any]) -> Any:
    cfg = make()
    for key, value in overrides.items():
        set_key(cfg, key, value)
    return cfg


def allowed_cases(boundaries: list[Boundary]) -> list[Any]:
    cases = {describe(b.key, b.allowed, b.context): b for b in boundaries}
    return [pytest.param({**b.context, b.key: b.allowed}, id=i) for i, b in cases.items()]


def refused_cases(boundaries: list[Boundary]) -> list[Any]:
    return [
        pytest.param(
            {**b.context, b.key: b.refused},
            b.names or b.key,
            id=describe(b.key, b.refused, b.context),
        )
        for b in boundaries
    ]


def assert_refused(check: Any, cfg: Any, key: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{re.escape(key)}="):
        check(cfg)


# --------------------------------------------------------------------------------- training
def train_config() -> TrainConfig:
    """Defaults: a double gyre on [0, 2] x [0, 1], start (2, 1), goal (0.25, 0.8)."""
    return TrainConfig(flow=DoubleGyreConfig(), agent=SACConfig())


TRAIN_BOUNDARIES = [
    # flow: A = 0 would divide the observation by a zero maximum speed
    Boundary("flow.A", above(0.0), 0.0),
    Boundary("flow.A", 10.0, above(10.0)),
    Boundary("flow.eps", 0.0, below(0.0)),
    Boundary("flow.eps", 10.0, above(10.0)),
    Boundary("flow.omega", 0.0, below(0.0)),
    Boundary("flow.omega", 100.0, above(100.0)),
    # agent
    Boundary("agent.hidden_sizes", [1], [0]),
    Boundary("agent.hidden_sizes", [4096, 256], [4097, 256]),
    Boundary("agent.hidden_sizes", [256], []),
    Boundary("agent.lr", above(0.0), 0.0),
    Boundary("agent.lr", below(1.0), 1.0),
    Boundary("agent.lr_final", above(0.0), 0.0),
    Boundary("agent.lr_final", 3e-4, above(3e-4)),  # lr_final <= lr
    Boundary("agent.gamma", above(0.0), 0.0),
    Boundary("agent.gamma", below(1.0), 1.0),
    Boundary("agent.tau", above(0.0), 0.0),
    Boundary("agent.tau", 1.0, above(1.0)),
    Boundary("agent.batch_size", 1, 0),
    # at most 1e6 transitions an update (small networks: the update's activations fit anywhere)
    Boundary("agent.batch_size", 10**6, 10**6 + 1, {"agent.hidden_sizes": [16]}),
    Boundary("agent.buffer_size", 256, 255),  # >= batch_size
    Boundary("agent.alpha_init", above(0.0), 0.0),
    # below 2 log 2, the entropy of the uniform distribution on the action box [-1, 1]^2
    Boundary("agent.target_entropy", below(2 * math.log(2)), 2 * math.log(2)),
    Boundary("agent.max_alpha", 1.0, below(1.0)),  # >= alpha_init
    Boundary("agent.loss_function", "smooth_l1", "l1"),
    Boundary("agent.updates_per_frame", above(0.0), 0.0),
    Boundary("agent.updates_per_frame", 64.0, above(64.0)),
    Boundary("agent.n_steps", 1, 0),
    Boundary("agent.n_steps", 100, 101),
    Boundary("agent.priority_alpha", 0.0, below(0.0)),
    Boundary("agent.priority_alpha", 1.0, above(1.0)),
    Boundary("agent.priority_beta", 0.0, below(0.0)),
    Boundary("agent.priority_beta", 1.0, above(1.0)),
    # env: start and goal in the closed domain [0, 2] x [0, 1]
    Boundary("env.num_agents", 1, 0),
    Boundary("env.num_agents", 100_000, 100_001),
    Boundary("env.start", [0.0, 1.0], [below(0.0), 1.0]),
    Boundary("env.start", [2.0, 1.0], [above(2.0), 1.0]),
    Boundary("env.start", [2.0, 0.0], [2.0, below(0.0)]),
    Boundary("env.start", [2.0, 1.0], [2.0, above(1.0)]),
    Boundary("env.start", [2.0, 1.0], [2.0]),
    Boundary("env.start", [2.0, 1.0], [2.0, 1.0, 0.0]),
    Boundary("env.goal", [0.0, 0.8], [below(0.0), 0.8]),
    Boundary("env.goal", [2.0, 0.8], [above(2.0), 0.8]),
    Boundary("env.goal", [0.25, 0.0], [0.25, below(0.0)]),
    Boundary("env.goal", [0.25, 1.0], [0.25, above(1.0)]),
    Boundary("env.goal", [0.25, 0.8], [0.25]),
    # the goal farther than arrival_radius from the start (2, 1): 1 - 0.9375 = 0.0625 exactly
    Boundary("env.goal", [2.0, below(0.9375)], [2.0, 0.9375], {"env.arrival_radius": 0.0625}),
    Boundary("env.propel_max", above(0.0), 0.0),
    Boundary("env.dt", above(0.0), 0.0, {"env.t_max": 2 * above(0.0)}),
    Boundary("env.t_max", above(0.1), 0.1),  # > dt
    # at most 1e5 steps an episode: t_max / dt <= 1e5 (t_max = 20)
    Boundary("env.dt", 20 / 1e5, below(20 / 1e5)),
    Boundary("env.t_max", 1e5 * 0.1, above(1e5 * 0.1), names="env.dt"),
    Boundary("env.time_bonus", 0.0, below(0.0)),
    Boundary("env.arrival_radius", above(0.0), 0.0),
    Boundary("env.arrival_radius", below(1.0), 1.0),  # < min(length, height)
    Boundary("env.random_start_fraction", 0.0, below(0.0)),
    Boundary("env.random_start_fraction", 1.0, above(1.0)),
    Boundary("env.random_start_time", 0.0, below(0.0)),
    Boundary("env.random_start_time", below(1.0), 1.0),
    # train, eval
    *(
        Boundary(f"train.{name}", 1, 0)
        for name in ("total_frames", "steps_per_batch", "eval_every_frames")
    ),
    Boundary("train.steps_per_batch", 10**6, 10**6 + 1, {"env.num_agents": 1}),
    Boundary("train.checkpoint_every_frames", 1, 0),
    Boundary("train.init_random_frames", 0, -1),
    Boundary("train.eval_snapshot_every", 0, -1),
    Boundary("train.threads", 1, 0),
    Boundary("train.threads", 1024, 1025),
    Boundary("eval.validation_episodes", 1, 0),
    Boundary("eval.validation_episodes", 10_000, 10_001, {"train.eval_snapshot_every": 0}),
    Boundary("eval.test_episodes", 1, 0),
    Boundary("eval.test_episodes", 10_000, 10_001),
    Boundary("eval.test_phases", 0, -1),
    Boundary(
        "eval.start_square",
        0.0,
        below(0.0),
        {"eval.validation_episodes": 1, "eval.test_episodes": 1},
    ),
    Boundary("eval.start_square", 1.0, above(1.0)),  # the domain's smaller side
    # the double gyre's starts all at env.start: more would be copies of one episode
    Boundary("eval.validation_episodes", 1, 2, {"eval.start_square": 0.0, "eval.test_episodes": 1}),
    Boundary("eval.test_episodes", 1, 2, {"eval.start_square": 0.0, "eval.validation_episodes": 1}),
    # drawn origins and destinations are tested on held-out pairs
    Boundary("eval.pairs", 1, 0, {"env.start_box": [1.0, 0.0, 2.0, 1.0]}),
    Boundary("env.release_time_span", 0.0, below(0.0)),
    Boundary("env.integrator", "rk4", "rk3"),
    Boundary("env.substeps", 1, 0),
    Boundary("env.substeps", 1000, 1001),
    # train, eval, solved: a bar an evaluation can meet, within its metric's range
    Boundary("solved.min_success_rate", above(0.0), 0.0),
    Boundary("solved.min_success_rate", 1.0, above(1.0)),
    Boundary("solved.max_energy_ratio", above(0.0), 0.0),
    Boundary("solved.min_angle_correlation", -1.0, below(-1.0)),
    Boundary("solved.min_angle_correlation", below(1.0), 1.0),
    Boundary("solved.max_arrival_time", 0.1, below(0.1)),  # the earliest arrival: env.dt
    Boundary("solved.max_arrival_time", 0.5, below(0.5), {"env.dt": 0.5}),
    Boundary("seed", 0, -1),
    Boundary("seed", 2**63 - 1, 2**63),
    # which flow, agent, device; what the flow can be asked
    Boundary("flow.name", "double_gyre", "no_such_flow", names="flow"),
    Boundary("agent.name", "sac", "ppo", names="agent"),
    Boundary("agent.activation", "elu", "gelu"),
    Boundary("device", "cpu", "tpu"),
    Boundary("device", "cpu", "cuda:x"),  # the solver's check (flow.device)
    Boundary("device", "cpu", "cuda:7"),  # no CUDA here, or fewer devices
    Boundary("device", "cpu", "cpu:0"),
    Boundary("env.observe_temperature", False, True),  # the double gyre has no temperature
]


def test_the_defaults_pass():
    validate(train_config())
    rb_schema.validate(RayleighBenardConfig())


@pytest.mark.parametrize("overrides", allowed_cases(TRAIN_BOUNDARIES))
def test_the_last_allowed_training_value_passes(overrides):
    validate(configure(train_config, overrides))


@pytest.mark.parametrize("overrides, key", refused_cases(TRAIN_BOUNDARIES))
def test_the_first_refused_training_value_names_the_field(overrides, key):
    assert_refused(validate, configure(train_config, overrides), key)


@pytest.mark.parametrize(
    "overrides",
    [
        {"env.start_box": [1.0, 0.0, 2.0, 1.0]},
        {"env.goal_box": [0.0, 0.0, 1.0, 1.0], "env.observe_goal": True},
    ],
    ids=["start_box", "goal_box"],
)
def test_evaluation_episodes_at_drawn_pairs_of_the_double_gyre_are_distinct(overrides):
    validate(configure(train_config, {**overrides, "eval.validation_episodes": 4, "eval.pairs": 8}))
    with pytest.raises(ConfigError, match="copies of one deterministic episode"):
        validate(configure(train_config, {"eval.start_square": 0.0}))


def non_finite_cases(keys: list[str]) -> list[Any]:
    cases = []
    for key in keys:
        for value in (NAN, INF):
            cases.append(pytest.param(key, value, id=describe(key, value, {})))
    return cases


TRAIN_FLOATS = [
    "flow.A",
    "flow.eps",
    "flow.omega",
    "env.propel_max",
    "env.dt",
    "env.t_max",
    "env.time_bonus",
    "env.arrival_radius",
    "env.random_start_fraction",
    "env.random_start_time",
    "env.out_of_domain_reward",
    "env.timeout_reward",
    "agent.lr",
    "agent.lr_final",
    "agent.gamma",
    "agent.tau",
    "agent.alpha_init",
    "agent.max_alpha",
    "agent.target_entropy",
    "agent.updates_per_frame",
    "agent.priority_alpha",
    "agent.priority_beta",
    "solved.max_energy_ratio",
    "solved.min_angle_correlation",
    "solved.max_arrival_time",
    "solved.min_success_rate",
]


@pytest.mark.parametrize("key, value", non_finite_cases(TRAIN_FLOATS))
def test_a_non_finite_training_value_is_refused_naming_the_field(key, value):
    assert_refused(validate, configure(train_config, {key: value}), key)


@pytest.mark.parametrize("value", [NAN, INF], ids=repr)
@pytest.mark.parametrize("point", ["env.start", "env.goal"])
@pytest.mark.parametrize("axis", [0, 1], ids=["x", "y"])
def test_a_non_finite_coordinate_is_refused_naming_the_point(point, axis, value):
    cfg = train_config()
    coordinates = list(getattr(cfg.env, point.split(".")[1]))
    coordinates[axis] = value
    assert_refused(validate, configure(train_config, {point: coordinates}), point)


# --------------------------------------------------------------------------------- solver
RB_BOUNDARIES = [
    Boundary("flow.ra", above(0.0), 0.0),
    Boundary("flow.ra", 1.7976931348623157e308, INF),
    Boundary("flow.pr", above(0.0), 0.0),
    Boundary("flow.pr", 1.7976931348623157e308, INF),
    # at least MIN_RESOLUTION nodes across L: round(Gamma x 256) >= 8 from Gamma = 7.5 / 256
    Boundary("flow.aspect_ratio", 7.5 / 256, below(7.5 / 256)),
    Boundary("flow.aspect_ratio", 7.5 / 256, 0.0),
    Boundary("flow.resolution", rb_schema.MIN_RESOLUTION, rb_schema.MIN_RESOLUTION - 1),
    Boundary("flow.mach", above(0.0), 0.0),
    Boundary("flow.mach", rb_schema.MAX_MACH, above(rb_schema.MAX_MACH)),
    Boundary("flow.dtype", "float64", "float16"),
    Boundary("flow.duration", above(0.0), 0.0, {"flow.average_from": 0.0}),
    Boundary("flow.average_from", 0.0, below(0.0)),
    Boundary("flow.average_from", below(200.0), 200.0),  # < duration
    # at most MAX_SAMPLES samples over the duration (200): sample_every >= 200 / 1e6
    Boundary("flow.sample_every", 200 / rb_schema.MAX_SAMPLES, below(200 / rb_schema.MAX_SAMPLES)),
    Boundary("flow.sample_every", 200 / rb_schema.MAX_SAMPLES, 0.0),
    Boundary("flow.check_every", 1, 0),
    Boundary("flow.write_every", above(0.0), 0.0),
    Boundary("flow.max_velocity_lu", above(0.0), 0.0),
    Boundary("flow.max_velocity_lu", below(1.0), 1.0),
    Boundary("flow.perturbation", 0.0, below(0.0)),
    Boundary("flow.perturbation", 1.0, above(1.0)),  # the walls' temperatures differ by 1
    Boundary("flow.noise", 0.0, below(0.0)),
    Boundary("flow.noise", 1.0, above(1.0)),
]
RB_FLOATS = [
    "flow.ra",
    "flow.pr",
    "flow.aspect_ratio",
    "flow.mach",
    "flow.duration",
    "flow.average_from",
    "flow.sample_every",
    "flow.write_every",
    "flow.max_velocity_lu",
    "flow.perturbation",
    "flow.noise",
]


def rb_config() -> SimpleNamespace:
    """The solver's fields sit under ``flow`` in the messages, as in ``flow=rayleigh_benard``."""
    return SimpleNamespace(flow=RayleighBenardConfig())


def rb_validate(run: Any) -> None:
    rb_schema.validate(run.flow)


@pytest.mark.parametrize("overrides", allowed_cases(RB_BOUNDARIES))
def test_the_last_allowed_solver_value_passes(overrides):
    rb_validate(configure(rb_config, overrides))


@pytest.mark.parametrize("overrides, key", refused_cases(RB_BOUNDARIES))
def test_the_first_refused_solver_value_names_the_field(overrides, key):
    assert_refused(rb_validate, configure(rb_config, overrides), key)


@pytest.mark.parametrize("key, value", non_finite_cases(RB_FLOATS))
def test_a_non_finite_solver_value_is_refused_naming_the_field(key, value):
    assert_refused(rb_validate, configure(rb_config, {key: value}), key)


def test_a_compiled_update_without_a_cpp_compiler_is_refused_before_any_work(monkeypatch):
    from torch._inductor import cpp_builder, exc

    def no_compiler() -> str:
        raise exc.InvalidCxxCompiler

    cfg = configure(train_config, {"agent.compile": True})
    validate(cfg)  # this machine has one
    monkeypatch.setattr(cpp_builder, "get_cpp_compiler", no_compiler)
    assert_refused(validate, cfg, "agent.compile")
    validate(configure(train_config, {"agent.compile": False}))


# ------------------------------------------------------------------ honest evaluation counts
def test_a_recorded_flow_releases_its_evaluation_episodes_at_their_own_times():
    from migration.flows.rayleigh_benard import RecordedRayleighBenardConfig

    def rb(mode: str, **evaluation: Any) -> TrainConfig:
        cfg = TrainConfig(flow=RecordedRayleighBenardConfig(mode=mode), agent=SACConfig())
        cfg.eval.validation_episodes, cfg.eval.test_flow_seed = 32, 1
        for key, value in evaluation.items():
            setattr(cfg.eval, key, value)
        return cfg

    validate(rb("recorded"))  # 32 release times spread over the recording
    # live: every agent rides the one solver at one time: its episodes differ by their starts
    validate(rb("live"))
    assert_refused(validate, rb("live", start_square=0.0), "eval.validation_episodes")


# ------------------------------------------------------------------ allocations beyond memory
GIB = 2**30


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"agent.buffer_size": 40_000_000}, "agent.buffer_size"),
        ({"env.num_agents": 100_000, "train.steps_per_batch": 100}, "train.steps_per_batch"),
        (
            {"eval.validation_episodes": 10_000, "env.dt": 0.01},
            "eval.validation_episodes",
        ),
        ({"eval.pairs": 10_000, "env.observe_goal": True, "env.dt": 0.01}, "eval.pairs"),
        ({"train.eval_snapshot_every": 2}, "train.eval_snapshot_every"),  # 5121 snapshots
        ({"agent.batch_size": 1_000_000}, "agent.batch_size"),
    ],
    ids=["buffer", "collector batch", "evaluation", "pairs", "snapshots", "update"],
)
def test_an_allocation_beyond_memory_is_refused_naming_the_field_that_sizes_it(
    overrides, key, monkeypatch
):
    from migration import machine

    monkeypatch.setattr(machine, "physical_memory_bytes", lambda: 2 * GIB)
    validate(train_config())  # the defaults fit in 2 GiB
    assert_refused(validate, configure(train_config, overrides), key)
    monkeypatch.setattr(machine, "physical_memory_bytes", lambda: 1024 * GIB)
    validate(configure(train_config, overrides))


def test_more_policy_snapshots_than_an_evaluation_holds_are_refused():
    # 10240 updates between evaluations (8 batches of 1280 frames, one update a frame)
    validate(configure(train_config, {"train.eval_snapshot_every": 2}))  # 5121 policies
    assert_refused(
        validate,
        configure(train_config, {"train.eval_snapshot_every": 1}),
        "train.eval_snapshot_every",
    )


# ------------------------------------------------------------------ devices
def test_a_cuda_device_is_checked_as_the_solver_checks_it(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    validate(configure(train_config, {"device": "cuda"}))
    validate(configure(train_config, {"device": "cuda:0"}))
    with pytest.raises(ConfigError, match=r"^device='cuda:7' is not allowed: one of the 1 CUDA"):
        validate(configure(train_config, {"device": "cuda:7"}))
    for malformed in ("cuda:x", "cuda:-1", "cuda0", " cpu"):  # torch.device would raise
        assert_refused(validate, configure(train_config, {"device": malformed}), "device")
        assert_refused(rb_validate, configure(rb_config, {"flow.device": malformed}), "flow.device")


# ------------------------------------------------------------------ groups
def composed(*overrides: str):
    from hydra import compose, initialize_config_dir

    from migration import schema

    schema.register()
    conf = str(Path(__file__).resolve().parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        return compose("train", overrides=list(overrides))


@pytest.mark.parametrize("group", ["flow", "agent"])
def test_a_deleted_or_missing_group_is_one_line_naming_it(group):
    from omegaconf import OmegaConf

    from migration.schema import typed_config

    with pytest.raises(ConfigError, match=rf"^{group}=None is not allowed: one of .* missing"):
        typed_config(composed(f"~{group}"))
    raw = OmegaConf.to_container(composed(), resolve=True)
    del raw[group]
    with pytest.raises(ConfigError, match=rf"^{group}=None is not allowed"):
        typed_config(OmegaConf.create(raw))
    raw = OmegaConf.to_container(composed(), resolve=True)
    raw[group] = "sac"  # not a mapping
    with pytest.raises(ConfigError, match=rf"^{group}='sac' is not allowed"):
        typed_config(OmegaConf.create(raw))
    raw = OmegaConf.to_container(composed(), resolve=True)
    del raw[group]["name"]
    with pytest.raises(ConfigError, match=rf"^{group}.name=None is not allowed"):
        typed_config(OmegaConf.create(raw))


def test_a_value_of_the_wrong_type_in_a_stored_config_is_one_line_naming_it():
    from omegaconf import OmegaConf

    from migration.schema import typed_config

    raw = OmegaConf.to_container(composed(), resolve=True)
    raw["seed"] = "abc"
    with pytest.raises(ConfigError, match=r"^seed='abc' is not allowed"):
        typed_config(OmegaConf.create(raw))
