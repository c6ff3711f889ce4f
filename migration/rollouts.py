"""Deterministic rollouts of a policy in the evaluation environment, and the evaluations of a
policy, of its snapshots and over origin-destination pairs (:mod:`migration.metrics`)."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from migration.agents.naive import episodes_of, trajectory_energies
from migration.agents.sac import SnapshotPolicy, policy_snapshot
from migration.envs import ARRIVED, OUTCOME_NAMES, MigrationEnv
from migration.metrics import Evaluation, Trajectory, add_pair_metrics, evaluation_of


@torch.no_grad()
def rollout_smart(env: MigrationEnv, actor) -> list[Trajectory]:
    """Deterministic episodes of ``actor``, one per agent of ``env`` (all released at its start).

    Returns one dict per episode: the trajectory (``time`` ``[K+1]``, ``position`` ``[K+1, 2]``,
    ``fluid_velocity``, ``propel_velocity`` ``[K, 2]``, ``E_propel``, ``E_total`` ``[K+1]``),
    its ``return``, ``outcome`` name, ``arrived`` flag, ``release_time`` (its flow-time
    offset) and its ``start`` and ``goal`` ``[2]``.
    """
    max_steps = math.ceil(env.task.t_max / env.task.dt - 1e-6)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        data = rollout_until_all_done(env, actor, max_steps)  # [N, K]
    # plain tensors of all N episodes at once; each episode is then a slice of them
    done = data["next", "done"].squeeze(-1)  # [N, K]
    k = done.shape[1]
    first_done = torch.where(done.any(1), done.long().argmax(1), k - 1)  # [N]
    steps = (first_done + 1).tolist()  # of each episode, up to its first done
    time = torch.cat([data["time"][:, :1, 0], data["next", "time"][..., 0]], 1)  # [N, K+1]
    position = torch.cat([data["position"][:, :1], data["next", "position"]], 1)  # [N, K+1, 2]
    u_fluid, u_propel = data["next", "fluid_velocity"], data["next", "propel_velocity"]
    reward = data["next", "reward"][..., 0]  # [N, K]
    outcome = data["next", "outcome"][torch.arange(len(done)), first_done, 0].tolist()  # [N]
    finite = torch.isfinite(data["action"]).all(-1)  # [N, K]
    offset, start, goal = (
        data["flow_time_offset"][:, 0, 0],
        data["position"][:, 0],
        data["goal"][:, 0],
    )
    e_total = None  # the paper's step: the velocities at each step's start, held over dt
    if env.task.integrator != "euler" or env.task.substeps > 1:  # as integrated along the path
        e_total = data["next", "E_total"][..., 0] - data["E_total"][..., 0]  # [N, K]
    dt = env.task.dt
    trajectories = trajectory_energies(time, position, u_fluid, u_propel, dt, None, e_total)
    episodes = episodes_of(trajectories, steps)
    for i, (episode, n) in enumerate(zip(episodes, steps, strict=True)):
        episode.update(
            {
                "return": float(reward[i, :n].sum()),
                "outcome": OUTCOME_NAMES[outcome[i]],
                "arrived": outcome[i] == ARRIVED,
                "action_finite": bool(finite[i, :n].all()),
                "release_time": float(offset[i]),
                "start": start[i],
                "goal": goal[i],
            }
        )
    return episodes


def rollout_until_all_done(env: MigrationEnv, policy, max_steps: int) -> TensorDictBase:
    """The steps ``[N, K]`` of all N agents of ``env`` from its reset, until every agent has
    been done at least once, or for ``max_steps``.

    An agent's steps after its first done are not read, so it steps on with the others, where
    TorchRL's ``env.rollout(break_when_all_done=True)`` would keep it still by merging each of
    its steps with its last one (``torch.where`` over the whole step, a large share of an
    evaluation's time); the steps up to each agent's first done are the same to the bit.
    """
    tensordict = env.reset()
    steps = []
    done_once = torch.zeros(env.batch_size, dtype=torch.bool, device=env.device)  # [N]
    for _ in range(max_steps):
        tensordict = env.step(policy(tensordict))
        steps.append(tensordict)
        done_once |= tensordict["next", "done"].squeeze(-1)
        if done_once.all():
            break
        tensordict = step_mdp(tensordict)  # the next step's input: its "next" entries
    return torch.stack(steps, dim=env.batch_dims)


def evaluate_policy(env: MigrationEnv, actor) -> Evaluation:
    """Metrics of a policy (the keys of ``eval/metrics.json``) over the episodes of ``env``.

    ``env`` holds one agent per evaluation episode, every one released at ``env.task.start``
    (each at its own flow time), or each at its own origin-destination pair. Energies are
    compared only where the smart agent arrived: the naive agent is defined by the same arrival
    time, so an episode that does not arrive has no energy ratio (all energy figures are None
    when none arrives).
    """
    return evaluation_of(env, rollout_smart(env, actor))


def evaluate_actor(env: MigrationEnv, actor) -> Evaluation:
    """:func:`evaluate_policy` of a trained actor (:func:`migration.agents.sac.make_actor`),
    through :class:`SnapshotPolicy` as every evaluation of one is: the evaluation of a snapshot
    during training and that of the same policy saved and loaded agree to the bit."""
    return evaluate_snapshots(env, actor, [policy_snapshot(actor)])[0]


def evaluate_snapshots(env: MigrationEnv, actor, snapshots: list) -> list[Evaluation]:
    """:func:`evaluate_policy` of each of S parameter snapshots of ``actor``
    (:func:`migration.agents.sac.policy_snapshot`), all in one rollout.

    ``env`` holds S times the E episodes of one evaluation (``make_validation_env(..., copies=S)``),
    snapshot s acting for agents ``s*E .. (s+1)*E - 1``; each evaluation is, to the bit, the one
    the snapshot gets alone (S = 1) on E agents (tests/test_snapshots.py).
    """
    smart = rollout_smart(env, SnapshotPolicy(actor, snapshots))
    e = len(smart) // len(snapshots)  # episodes per evaluation
    return [evaluation_of(env, smart[s * e : (s + 1) * e]) for s in range(len(snapshots))]


def evaluate_pairs(env: MigrationEnv, actor) -> Evaluation:
    """:func:`evaluate_actor` over an ``env`` of one agent per origin-destination pair (the
    test set of ``eval.pairs``: :func:`migration.build.make_test_envs`), with the metrics of the
    pairs (:func:`migration.metrics.add_pair_metrics`)."""
    evaluation = evaluate_actor(env, actor)
    add_pair_metrics(evaluation)
    return evaluation
