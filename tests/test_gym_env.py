"""The tasks as Gymnasium environments: Gymnasium's checker, the same trajectories as the TorchRL
environment to the bit, the vector env as the batched one, and a foreign policy scored on the
test set."""

import json
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from hydra import compose, initialize_config_dir
from torchrl.envs.utils import step_mdp

import migration  # noqa: F401 (registers the environments)
from migration import build, schema
from migration.checks import ConfigError
from migration.envs import OUTCOME_NAMES, MigrationEnv
from migration.evaluate import evaluate_callable
from migration.gym_env import (
    DoubleGyreEnv,
    DoubleGyreVectorEnv,
    RayleighBenardEnv,
    RayleighBenardVectorEnv,
    task_config,
)
from tests.cases.test_rayleigh_benard_case import TINY_RECORDING, TINY_TASK
from tests.conftest import ROOT

schema.register()

# What Gymnasium's checker says of any unbounded Box: the TorchRL spec is unbounded on purpose.
UNBOUNDED = ("minimum value is -infinity", "maximum value is infinity")
# The double gyre from a start the current carries to the goal, in short episodes with exploring
# starts: arrivals, exits and timeouts.
SHORT_TASK = dict(start=[0.15, 0.8], t_max=3.0, random_start_fraction=0.5)


def composed(*overrides: str) -> schema.TrainConfig:
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return schema.typed_config(compose("train", overrides=list(overrides)))


@pytest.fixture(scope="module")
def rb_config(tiny_recordings) -> schema.TrainConfig:
    """The recorded Rayleigh-Benard task on the suite's tiny recordings."""
    return composed(
        *TINY_RECORDING, *TINY_TASK, "env.t_max=3.0", f"flow.cache_dir={tiny_recordings}"
    )


def checked(env) -> list[str]:
    """``check_env`` of ``env``; the warnings it gave besides :data:`UNBOUNDED`'s."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught if not any(u in str(w.message) for u in UNBOUNDED)]


# ------------------------------------------------------------------- the environments
@pytest.mark.parametrize("flow", ["double_gyre", "rayleigh_benard"])
def test_the_task_is_the_one_training_composes(flow):
    ours, trained = task_config(flow), composed(f"flow={flow}")  # nothing built yet
    for part in ("flow", "env", "eval", "solved"):
        assert getattr(ours, part) == getattr(trained, part), part


def test_keyword_arguments_change_the_flow_and_the_task_and_are_checked():
    cfg = task_config("double_gyre", A=0.12, eps=0.1, start=(1.5, 0.5), propel_max=0.2)
    assert (cfg.flow.A, cfg.flow.eps, cfg.env.start, cfg.env.propel_max) == (
        0.12,
        0.1,
        [1.5, 0.5],
        0.2,
    )
    env = gymnasium.make("migration/DoubleGyre-v0", omega=1.0, random_start_fraction=0.0)
    assert (
        env.unwrapped.core.flow.omega == 1.0 and env.unwrapped.core.task.random_start_fraction == 0
    )
    with pytest.raises(TypeError, match="'speed'"):
        task_config("double_gyre", speed=1.0)
    with pytest.raises(ConfigError, match=r"^env.start="):
        task_config("double_gyre", start=[3.0, 0.5])
    with pytest.raises(ConfigError, match=r"^flow.A="):
        task_config("double_gyre", A=-1.0)


def test_registered_on_import_without_importing_the_environments():
    code = (
        "import sys, gymnasium, migration; "
        "assert 'migration/DoubleGyre-v0' in gymnasium.registry; "
        "assert 'migration/RayleighBenard-v0' in gymnasium.registry; "
        "assert 'migration.gym_env' not in sys.modules and 'torch' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=60)
    assert isinstance(gymnasium.make("migration/DoubleGyre-v0").unwrapped, DoubleGyreEnv)
    vector = gymnasium.make_vec("migration/DoubleGyre-v0", num_envs=3)
    assert isinstance(vector, DoubleGyreVectorEnv) and vector.num_envs == 3
    assert vector.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP


def test_the_double_gyre_passes_gymnasiums_checker():
    env = gymnasium.make("migration/DoubleGyre-v0")
    assert checked(env.unwrapped) == []
    assert env.observation_space.shape == (7,) and env.observation_space.dtype == np.float32
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)


def test_the_rayleigh_benard_flow_passes_gymnasiums_checker(rb_config):
    env = gymnasium.make("migration/RayleighBenard-v0", config=rb_config)
    assert isinstance(env.unwrapped, RayleighBenardEnv)
    assert checked(env.unwrapped) == []


def act(obs: np.ndarray, episode: int, noise: torch.Generator) -> np.ndarray:
    """Towards the goal in even episodes, away from it in odd ones, with noise; ``[..., 2]``."""
    to_goal = obs[..., 5:7] / np.abs(obs[..., 5:7]).max(-1, keepdims=True)
    jitter = 2 * torch.rand(to_goal.shape, generator=noise).numpy() - 1
    sign = np.where(np.asarray(episode) % 2 == 0, 1.0, -1.0)[..., None]
    return np.clip(sign * to_goal + 0.5 * jitter, -1, 1).astype(np.float32)


def same_step(info: dict, gym_step: tuple, torchrl_next) -> None:
    """One step of the Gymnasium env (``obs, reward, terminated, truncated``, its ``info``) is
    the TorchRL env's (its ``"next"`` entries of one agent), to the bit."""
    obs, reward, terminated, truncated = gym_step
    assert torch.equal(torch.from_numpy(obs), torchrl_next["observation"][0])
    assert reward == torchrl_next["reward"].item()
    assert terminated == torchrl_next["terminated"].item()
    assert truncated == torchrl_next["truncated"].item()
    assert info["outcome"] == OUTCOME_NAMES[torchrl_next["outcome"].item()]
    for key in ("E_propel", "E_total", "episode_return", "time"):
        assert info[key] == torchrl_next[key].item(), key
    assert np.array_equal(info["position"], torchrl_next["position"][0].numpy())


@pytest.mark.parametrize("flow", ["double_gyre", "rayleigh_benard"])
def test_the_gymnasium_env_steps_as_the_torchrl_env_to_the_bit(flow, request):
    if flow == "double_gyre":
        cfg, make, episodes = task_config(flow, **SHORT_TASK), DoubleGyreEnv, 30
    else:
        cfg, make, episodes = request.getfixturevalue("rb_config"), RayleighBenardEnv, 6
    seed = 7
    reference = MigrationEnv(build.make_flow(cfg.flow), build.task_params(cfg.env), 1, seed=seed)
    env = make(config=cfg)
    noise = torch.Generator().manual_seed(0)
    td = reference.reset()
    obs, info = env.reset(seed=seed)
    outcomes = []
    for episode in range(episodes):
        assert torch.equal(torch.from_numpy(obs), td["observation"][0])
        assert info["outcome"] == "running" and info["time"] == td["time"].item()
        done = False
        while not done:
            action = act(obs, episode, noise)
            td["action"] = torch.from_numpy(action)[None]
            td = reference.step(td)
            obs, reward, terminated, truncated, info = env.step(action)
            same_step(info, (obs, reward, terminated, truncated), td["next"])
            td = step_mdp(td)
            done = terminated or truncated
        outcomes.append(info["outcome"])
        td = reference.reset()
        obs, info = env.reset()
    if flow == "double_gyre":  # every ending compared
        assert {"arrived", "left", "timeout"} <= set(outcomes), outcomes


def test_the_vector_env_steps_as_the_batched_torchrl_env_to_the_bit():
    cfg, n, seed = task_config("double_gyre", **SHORT_TASK), 8, 3
    reference = MigrationEnv(build.make_flow(cfg.flow), build.task_params(cfg.env), n, seed=seed)
    env = DoubleGyreVectorEnv(num_envs=n, config=cfg)
    noise = torch.Generator().manual_seed(0)
    td = reference.reset()
    obs, _ = env.reset(seed=seed)
    episodes = np.zeros(n, dtype=int)  # of each agent, so far
    outcomes = []
    for _ in range(150):
        assert torch.equal(torch.from_numpy(obs), td["observation"])
        actions = act(obs, episodes, noise)
        td["action"] = torch.from_numpy(actions)
        stepped, td = reference.step_and_maybe_reset(td)
        obs, reward, terminated, truncated, info = env.step(actions)
        after = stepped["next"]
        assert np.array_equal(reward, after["reward"][:, 0].double().numpy())
        assert np.array_equal(terminated, after["terminated"][:, 0].numpy())
        assert np.array_equal(truncated, after["truncated"][:, 0].numpy())
        done = terminated | truncated
        if not done.any():
            assert "final_obs" not in info
            continue
        assert np.array_equal(info["_final_obs"], done)
        assert torch.equal(torch.from_numpy(info["final_obs"]), after["observation"])
        final = [OUTCOME_NAMES[o] for o in after["outcome"][:, 0].tolist()]
        assert list(info["final_info"]["outcome"]) == final
        assert set(info["outcome"][done]) == {"running"}  # the next releases
        outcomes += [final[i] for i in np.flatnonzero(done)]
        episodes += done
    assert {"arrived", "left", "timeout"} <= set(outcomes), outcomes


def test_the_rayleigh_benard_vector_env_steps_and_takes_one_seed(rb_config):
    env = gymnasium.make_vec("migration/RayleighBenard-v0", num_envs=4, config=rb_config)
    assert isinstance(env, RayleighBenardVectorEnv)
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 7) and obs.dtype == np.float32 and info["outcome"].shape == (4,)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (4, 7) and reward.shape == terminated.shape == truncated.shape == (4,)
    with pytest.raises(TypeError, match="one integer seed"):
        env.reset(seed=[0, 1, 2, 3])


# ------------------------------------------------------------------- a foreign policy
def test_a_callable_is_scored_on_the_test_set_against_the_naive_agent(tmp_path):
    cfg = task_config("double_gyre")
    cfg.eval.test_episodes, cfg.eval.test_phases = 8, 0

    def straight_at_the_goal(obs: np.ndarray) -> np.ndarray:  # [N, 7] -> [N, 2]
        to_goal = obs[:, 5:7]
        return to_goal / np.abs(to_goal).max(1, keepdims=True)

    evaluation = evaluate_callable(cfg, straight_at_the_goal, out=tmp_path / "eval")
    metrics = evaluation.metrics
    assert metrics["episodes"] == 8 and len(metrics["outcomes"]) == 8
    assert len(evaluation.naive) == 8 and 0.0 <= metrics["success_rate"] <= 1.0
    assert metrics["starts"][0] == cfg.env.start  # episode 0: the paper's start
    written = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert written["set"] == "test" and written["outcomes"] == metrics["outcomes"]
    assert (tmp_path / "eval" / "Fig-DG-energy-compare.png").is_file()
