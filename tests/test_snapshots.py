"""Policy snapshots: several parameter sets of one actor evaluated in one batched rollout."""

from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from migration import build
from migration.agents.sac import SnapshotPolicy, make_actor, policy_network, policy_snapshot
from migration.checkpoint import load_checkpoint
from migration.persistence import TrainingState, stored_config
from migration.rollouts import evaluate_snapshots
from migration.run_folder import RunFolder


def nudged_snapshots(actor, count: int, size: float = 0.05) -> list[TensorDict]:
    """``count`` snapshots of ``actor``, its parameters moved at random before each."""
    snapshots = []
    for _ in range(count):
        with torch.no_grad():
            for param in actor.parameters():
                param.add_(size * torch.randn_like(param))
        snapshots.append(policy_snapshot(actor))
    return snapshots


@pytest.mark.parametrize("activation", ["relu", "silu"])
def test_each_snapshot_acts_alone_as_among_others_and_as_the_actor_with_its_parameters(activation):
    torch.manual_seed(0)
    actor = make_actor(7, Bounded(-1.0, 1.0, shape=(2,)), [32, 32], activation)
    snapshots = nudged_snapshots(actor, 4)
    now = policy_snapshot(actor)
    episodes = 3  # agents per snapshot
    observation = torch.randn(4 * episodes, 7)

    def actions(policy, rows: slice) -> torch.Tensor:
        count = rows.stop - rows.start
        return policy(TensorDict(observation=observation[rows], batch_size=[count]))["action"]

    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        batched = actions(SnapshotPolicy(actor, snapshots), slice(0, 4 * episodes))
        for s, snapshot in enumerate(snapshots):
            rows = slice(s * episodes, (s + 1) * episodes)
            assert torch.equal(batched[rows], actions(SnapshotPolicy(actor, [snapshot]), rows))
            with snapshot.to_module(policy_network(actor)):
                torch.testing.assert_close(batched[rows], actions(actor, rows))
    assert (policy_snapshot(actor) == now).all()  # the actor keeps its own parameters
    assert len({tuple(batched[s * episodes].tolist()) for s in range(4)}) == 4  # four policies


def test_a_snapshots_action_is_torchrls_deterministic_tanh_normal_action_to_the_bit():
    torch.manual_seed(0)
    actor = make_actor(7, Bounded(-1.0, 1.0, shape=(2,)), [32, 32])
    with torch.no_grad():  # locs from about -60 to 90: tanh saturates, where the safe tanh clips
        policy_network(actor)[0][-1].weight.mul_(200.0)
    policy = SnapshotPolicy(actor, nudged_snapshots(actor, 3))
    observation = torch.randn(3 * 50, 7)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        action = policy(TensorDict(observation=observation, batch_size=[150]))["action"]
        loc, scale = policy._batched(
            policy.network, policy.stacked, observation.unflatten(0, (3, -1))
        )
        expected = actor.module[1](
            TensorDict(loc=loc.flatten(0, 1), scale=scale.flatten(0, 1), batch_size=[150])
        )["action"]
    assert torch.equal(action, expected)
    assert (action.abs() == 1).logical_not().all() and (action.abs() > 0.9999).any()


def test_copies_of_the_evaluation_env_repeat_its_releases_and_pairs(tiny_run):
    cfg = stored_config(RunFolder(tiny_run))
    cfg.eval.validation_episodes = 2
    cfg.env.start_box, cfg.env.goal_box = [1.2, 0.2, 1.8, 0.8], None
    flow = build.make_flow(cfg.flow)
    one, three = build.make_validation_env(cfg, flow), build.make_validation_env(cfg, flow, 3)
    assert three.num_agents == 3 * one.num_agents == 6
    first, copies = one.reset(), three.reset()
    for key in ("position", "goal", "flow_time_offset"):
        assert torch.equal(copies[key], first[key].repeat(3, *[1] * (first[key].dim() - 1)))


def test_each_snapshots_evaluation_is_its_own_evaluation_alone(tiny_run):
    """The metrics of a snapshot in the batched rollout are, to the bit, those of the snapshot
    evaluated alone, on the run's own task."""
    run = RunFolder(tiny_run)
    cfg = stored_config(run)
    cfg.env.t_max = 8.0  # long enough for some releases to arrive
    flow = build.make_flow(cfg.flow)
    alone_env = build.make_validation_env(cfg, flow)
    actor = build.load_policy(cfg, alone_env, run.checkpoint("best.pt"))
    torch.manual_seed(1)
    snapshots = [policy_snapshot(actor), *nudged_snapshots(actor, 4, size=0.3)]
    batched = evaluate_snapshots(build.make_validation_env(cfg, flow, 5), actor, snapshots)
    assert len(batched) == 5
    for snapshot, evaluation in zip(snapshots, batched, strict=True):
        (alone,) = evaluate_snapshots(alone_env, actor, [snapshot])
        assert repr(evaluation.metrics) == repr(alone.metrics)  # repr: nan as "nan"
        assert torch.equal(evaluation.smart[0]["position"], alone.smart[0]["position"])
    assert len({evaluation.metrics["return"] for evaluation in batched}) == 5


def test_a_snapshot_saved_as_the_policy_holds_its_parameters_not_the_actors(tmp_path):
    torch.manual_seed(0)
    actor = make_actor(7, Bounded(-1.0, 1.0, shape=(2,)), [16, 16])
    (snapshot,) = nudged_snapshots(actor, 1)
    nudged_snapshots(actor, 1)  # the actor moves on
    now = actor.state_dict()
    state = SimpleNamespace(actor=actor)
    TrainingState.save_policy(state, tmp_path / "snapshot.pt", {"return": 1.0}, snapshot)
    TrainingState.save_policy(state, tmp_path / "now.pt", {"return": 2.0}, policy_snapshot(actor))
    saved, saved_now = (load_checkpoint(tmp_path / f"{n}.pt")["actor"] for n in ("snapshot", "now"))
    fresh = make_actor(7, Bounded(-1.0, 1.0, shape=(2,)), [16, 16])
    fresh.load_state_dict(saved)
    assert (policy_snapshot(fresh) == snapshot).all()
    assert all(torch.equal(saved_now[k], now[k]) for k in now)
    assert not all(torch.equal(saved[k], now[k]) for k in now)
    assert all(torch.equal(v, now[k]) for k, v in actor.state_dict().items())
