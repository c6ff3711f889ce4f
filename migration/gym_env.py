"""The tasks as Gymnasium environments: migration/DoubleGyre-v0, migration/RayleighBenard-v0.

Both are front-ends of :class:`migration.envs.MigrationEnv`, driven through its plain-torch
``release_state()`` and ``advance_state(state, action)``: the flow, the kinematics, the reward,
the termination and the truncation are the TorchRL environment's own, and so are the random
draws of the releases (one ``torch.Generator``, seeded by ``reset(seed=...)``). For the same seed
and actions the observations, rewards, flags and outcomes are the TorchRL environment's to the
bit on the CPU (tests/test_gym_env.py).

- :class:`MigrationGymEnv` (``gymnasium.make``): one agent, a ``MigrationEnv`` of one.
- :class:`MigrationVectorEnv` (``gymnasium.make_vec``): N agents stepped as one batch, one
  ``MigrationEnv`` of N, with same-step autoreset (``AutoresetMode.SAME_STEP``): where an agent
  terminates or truncates, the step returns its flags and reward, the observation of its next
  release in ``obs`` and its last observation and info in ``info["final_obs"]`` and
  ``info["final_info"]`` (masks ``info["_final_obs"]``, ``info["_final_info"]``). A step in
  which some agents are done releases all N afresh and keeps the release of the done ones, as
  the TorchRL environment's partial reset does (``step_and_maybe_reset``, the collector of
  training): the vector env follows the batched ``MigrationEnv`` to the bit.

The task is the one ``python -m migration.train flow=<name>`` trains on (:func:`task_config`):
the flow's case defaults (:mod:`migration.cases`) under the schema's defaults, exploring starts
included; keyword arguments change any field of the task (``start``, ``goal``, ``propel_max``,
``random_start_fraction``, ``random_start_time``, ``dt``, ``t_max``, ...) or of the flow (``A``,
``eps``, ``omega`` of the double gyre; ``flow={...}`` for any, ``seed`` and ``device`` of a
recorded flow among them), or ``config=`` gives a whole :class:`migration.schema.TrainConfig`
(a run's: ``migration.persistence.stored_config``). The recorded flow is found or produced in
``flow.cache_dir`` (default ``outputs/recordings``, relative to the working folder) as in
training.

Spaces: observation ``Box(-inf, inf, (D,), float32)``, the TorchRL environment's unbounded
``observation`` (an agent's last observation as it leaves the domain lies outside [-1, 1]);
action ``Box(-1, 1, (2,), float32)``, ``u_propel = propel_max * action``. ``info``: ``E_propel``,
``E_total``, ``episode_return``, ``outcome`` (``"running"``, ``"arrived"``, ``"left"``,
``"timeout"``), ``position``, ``time`` and ``goal`` after the step.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from migration import build, schema
from migration.agents.sac import SACConfig
from migration.cases import cases
from migration.checks import require
from migration.envs import OUTCOME_NAMES, MigrationEnv
from migration.envs.migration_env import STATE_KEYS

# Flow fields that are not keyword arguments of their own: set them through ``flow={...}``.
FLOW_ONLY = ("name", "seed", "device")
ACTION_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)


def task_config(
    flow_name: str, flow: dict[str, Any] | None = None, device: str = "cpu", **changes: Any
) -> schema.TrainConfig:
    """The config ``python -m migration.train flow=<flow_name>`` composes (the schemas' defaults
    under the case's), with ``flow`` (fields of the flow's schema) and ``changes`` (fields of
    :class:`migration.schema.EnvConfig` but ``num_agents``, or of the flow's schema but
    :data:`FLOW_ONLY`) set, and the task checked as training checks it."""
    case = cases()[flow_name]
    env_fields = {f.name for f in fields(schema.EnvConfig)} - {"num_agents"}
    flow_fields = {f.name for f in fields(case.schema)} - {"name"}
    flow_values, env_values = dict(flow or {}), dict(case.defaults.get("env", {}))
    for key, value in changes.items():
        if key in env_fields:
            env_values[key] = list(value) if isinstance(value, tuple | np.ndarray) else value
        elif key in flow_fields and key not in FLOW_ONLY:
            flow_values[key] = value
        else:
            raise TypeError(
                f"{flow_name}: unexpected keyword argument {key!r}: a field of the task "
                f"({', '.join(sorted(env_fields))}) or of the flow "
                f"({', '.join(sorted(flow_fields - set(FLOW_ONLY)))}; flow={{...}} for any)"
            )
    unknown = set(flow_values) - flow_fields
    require(not unknown, "flow", sorted(unknown), f"fields of {case.schema.__name__}")
    defaults = case.defaults
    cfg = schema.TrainConfig(
        flow=case.schema(**flow_values),
        agent=SACConfig(),  # not read by the environment
        env=schema.EnvConfig(**env_values),
        train=schema.TrainLoopConfig(**defaults.get("train", {})),
        eval=schema.EvalConfig(**defaults.get("eval", {})),
        solved=schema.SolvedConfig(**defaults.get("solved", {})),
        device=device,
    )
    schema.validate_task(cfg)
    return cfg


def resolved_config(
    flow_name: str, config: schema.TrainConfig | None, device: str | None, task: dict[str, Any]
) -> schema.TrainConfig:
    """``config`` (its own device unless ``device`` is given), else :func:`task_config` of
    ``task`` (on ``device``, default the CPU)."""
    if config is None:
        return task_config(flow_name, device=device or "cpu", **task)
    if task:
        raise TypeError(f"config= or the task's keyword arguments, not both: {sorted(task)}")
    return config if device is None else replace(config, device=device)


def make_core(cfg: schema.TrainConfig, num_agents: int) -> MigrationEnv:
    """The ``MigrationEnv`` of ``num_agents`` agents of ``cfg``'s task, built as training builds
    its environment (:func:`migration.build.make_env`)."""
    cfg = replace(cfg, env=replace(cfg.env, num_agents=num_agents))
    return build.make_env(cfg, build.make_flow(cfg.flow))


def observation_space(env: MigrationEnv) -> spaces.Box:
    """One agent's observation: ``env.observation_size`` float32, unbounded as its spec."""
    return spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)


def agent_infos(state: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    """The info entries of all N agents of ``state``: arrays ``[N]`` (``position``, ``goal``
    ``[N, 2]``)."""

    def column(key: str) -> np.ndarray:
        return state[key][:, 0].cpu().numpy().astype(np.float64)

    return {
        "E_propel": column("E_propel"),
        "E_total": column("E_total"),
        "episode_return": column("episode_return"),
        "outcome": np.array([OUTCOME_NAMES[int(o)] for o in state["outcome"][:, 0]]),
        "position": state["position"].cpu().numpy().copy(),
        "time": column("time"),
        "goal": state["goal"].cpu().numpy().copy(),
    }


def observations(state: dict[str, torch.Tensor]) -> np.ndarray:
    """The observations ``[N, D]`` float32 of ``state``, in an array of their own."""
    return state["observation"].cpu().numpy().copy()


def actions_tensor(actions: Any, env: MigrationEnv) -> torch.Tensor:
    """Actions (an array of N x 2 numbers) as the TorchRL environment's ``[N, 2]`` float32."""
    array = np.asarray(actions, dtype=np.float32).reshape(env.num_agents, 2)
    return torch.as_tensor(array, device=env.device)


class Seeding:
    """``reset(seed=...)`` of a Gymnasium front-end: an integer seeds the ``MigrationEnv``'s
    generator (as ``MigrationEnv(..., seed=seed)`` would); None keeps its stream, or on a first
    reset seeds it from Gymnasium's ``np_random`` (fresh entropy, as Gymnasium's own)."""

    core: MigrationEnv
    seeded: bool = False

    def seed_core(self, seed: int | None) -> None:
        if seed is None and not self.seeded:
            seed = int(self.np_random.integers(2**63 - 1))
        if seed is not None:
            self.core.set_seed(int(seed))
            self.seeded = True


class MigrationGymEnv(Seeding, gymnasium.Env):
    """One agent of the task as a ``gymnasium.Env`` (see the module's docstring)."""

    metadata = {"render_modes": []}
    flow_name = "double_gyre"

    def __init__(
        self, config: schema.TrainConfig | None = None, device: str | None = None, **task: Any
    ):
        self.config = resolved_config(self.flow_name, config, device, task)
        self.core = make_core(self.config, 1)
        self.observation_space = observation_space(self.core)
        self.action_space = ACTION_SPACE
        self.state: dict[str, torch.Tensor] | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.seed_core(seed)
        self.state = self.core.release_state()
        return observations(self.state)[0], self.info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("reset() the environment before its first step()")
        self.state = self.core.advance_state(self.state, actions_tensor(action, self.core))
        return (
            observations(self.state)[0],
            float(self.state["reward"][0, 0]),
            bool(self.state["terminated"][0, 0]),
            bool(self.state["truncated"][0, 0]),
            self.info(),
        )

    def info(self) -> dict[str, Any]:
        """The agent's info: numbers as Python floats, ``position`` and ``goal`` ``[2]``."""
        return {
            key: value[0] if value.ndim > 1 else value[0].item()
            for key, value in agent_infos(self.state).items()
        }


class MigrationVectorEnv(Seeding, VectorEnv):
    """``num_envs`` agents of the task stepped as one batch, a ``gymnasium.vector.VectorEnv``
    with same-step autoreset (see the module's docstring). ``reset(seed=s)`` takes one integer:
    the batch's releases are drawn from one generator. Rewards come as float64 (the float32
    rewards, exactly), flags as bool arrays ``[N]``."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}
    flow_name = "double_gyre"

    def __init__(
        self,
        num_envs: int = 1,
        config: schema.TrainConfig | None = None,
        device: str | None = None,
        **task: Any,
    ):
        self.config = resolved_config(self.flow_name, config, device, task)
        self.core = make_core(self.config, num_envs)
        self.num_envs = num_envs
        self.single_observation_space = observation_space(self.core)
        self.single_action_space = ACTION_SPACE
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.state: dict[str, torch.Tensor] | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None and not isinstance(seed, int | np.integer):
            raise TypeError(f"one integer seed for the batch, not {seed!r}")
        seed = None if seed is None else int(seed)
        super().reset(seed=seed)
        self.seed_core(seed)
        self.state = self.core.release_state()
        return observations(self.state), self.infos(self.state)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("reset() the environment before its first step()")
        stepped = self.core.advance_state(self.state, actions_tensor(actions, self.core))
        done = stepped["done"]  # [N, 1]
        reward = stepped["reward"][:, 0].cpu().numpy().astype(np.float64)
        terminated = stepped["terminated"][:, 0].cpu().numpy().copy()
        truncated = stepped["truncated"][:, 0].cpu().numpy().copy()
        self.state = stepped
        if not done.any():
            return observations(stepped), reward, terminated, truncated, self.infos(stepped)
        # as MigrationEnv's partial reset: all N released, the done ones' releases kept
        fresh = self.core.release_state()
        self.state = {k: torch.where(done, fresh[k], stepped[k]) for k in STATE_KEYS}
        infos = self.infos(self.state)
        mask = done[:, 0].cpu().numpy().copy()
        infos.update(
            final_obs=observations(stepped),
            _final_obs=mask,
            final_info=self.infos(stepped),
            _final_info=mask.copy(),
        )
        return observations(self.state), reward, terminated, truncated, infos

    def infos(self, state: dict[str, torch.Tensor]) -> dict[str, Any]:
        """Every agent's info (:func:`agent_infos`) with the masks ``_<key>`` (all true) of
        Gymnasium's vector infos."""
        infos = agent_infos(state)
        masks = {f"_{key}": np.ones(self.num_envs, dtype=bool) for key in infos}
        return {**infos, **masks}


class DoubleGyreEnv(MigrationGymEnv):
    """``migration/DoubleGyre-v0``: the paper's double-gyre task (Sec. III), one agent."""

    flow_name = "double_gyre"


class DoubleGyreVectorEnv(MigrationVectorEnv):
    """``migration/DoubleGyre-v0`` through ``gymnasium.make_vec``: N agents as one batch."""

    flow_name = "double_gyre"


class RayleighBenardEnv(MigrationGymEnv):
    """``migration/RayleighBenard-v0``: the recorded Rayleigh-Benard task (Sec. IV), one agent."""

    flow_name = "rayleigh_benard"


class RayleighBenardVectorEnv(MigrationVectorEnv):
    """``migration/RayleighBenard-v0`` through ``gymnasium.make_vec``: N agents as one batch."""

    flow_name = "rayleigh_benard"
