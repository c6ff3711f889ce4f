"""Open-loop reference: the propulsion schedule from the task's start with the highest return.

In a deterministic flow every policy from a fixed start and start time traces one trajectory,
so the best return any policy can reach from there is the best return of a schedule of actions
``a(t)``. :func:`cross_entropy_search` looks for it with the cross-entropy method, scoring each
candidate by the environment's own reward (paper eqs. 2-5), and :class:`OpenLoopPolicy` replays
it through the same evaluation as a trained policy. It is a yardstick for training, not an agent:
it knows the flow's future and cannot react.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from migration.envs import ARRIVED, MigrationEnv


class OpenLoopPolicy(TensorDictModuleBase):
    """Actions read from a schedule by time step: ``action = schedule[agent, round(t / dt)]``.

    Args:
        schedule: actions in [-1, 1], ``[K, 2]`` (every agent the same) or ``[N, K, 2]``.
        dt: the environment's time step; times past the schedule repeat its last action.
    """

    in_keys = ["time"]
    out_keys = ["action"]

    def __init__(self, schedule: torch.Tensor, dt: float):
        super().__init__()
        self.register_buffer("schedule", schedule.clamp(-1.0, 1.0))
        self.dt = dt

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        time = tensordict["time"][..., 0]  # [N]
        steps = self.schedule.shape[-2]
        k = (time / self.dt).round().long().clamp(0, steps - 1)  # [N]
        if self.schedule.dim() == 2:
            action = self.schedule[k]
        else:
            action = self.schedule[torch.arange(k.numel(), device=k.device), k]
        tensordict["action"] = action.to(time.dtype)
        return tensordict


@dataclass
class SearchSettings:
    population: int = 1000  # candidate schedules per iteration, stepped as one batched env
    elites: int = 100  # best candidates that set the next sampling distribution
    iterations: int = 150
    knot_spacing: float = 0.5  # flow time between the knots of the piecewise-linear schedule
    init_std: float = 2.0  # spread of the first knots, before tanh
    smoothing: float = 0.3  # weight of the elites' statistics in each update
    min_std: float = 0.01  # floor added to the spread, against early collapse
    distance_weight: float = 20.0  # ranks candidates that do not arrive by their closest approach
    seed: int = 0


@dataclass
class SearchResult:
    schedule: torch.Tensor  # [K, 2] actions in [-1, 1], one per time step
    score: float  # return of the best schedule found
    history: list[dict[str, float]]  # per iteration: best and elite-mean return, arrivals


def schedule_from_knots(knots: torch.Tensor, steps: int) -> torch.Tensor:
    """Actions ``[P, steps, 2]`` in (-1, 1) interpolated linearly between knots ``[P, J, 2]``."""
    joints = knots.shape[-2]
    position = torch.linspace(0, joints - 1, steps, device=knots.device)  # [steps]
    left = position.floor().long().clamp(max=joints - 2)
    weight = (position - left)[None, :, None]  # [1, steps, 1]
    return torch.tanh(knots[:, left] * (1 - weight) + knots[:, left + 1] * weight)


@torch.no_grad()
def score_schedules(
    env: MigrationEnv, schedules: torch.Tensor, distance_weight: float
) -> dict[str, torch.Tensor]:
    """Return of each schedule ``[P, K, 2]`` from the task's start, one agent each; ``[P]`` each.

    ``return`` sums the reward up to the episode's end; ``rank`` subtracts, for schedules that
    do not arrive, ``distance_weight`` times their closest approach to the goal.
    """
    steps = schedules.shape[1]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        data = env.rollout(
            steps, OpenLoopPolicy(schedules, env.task.dt), break_when_any_done=False
        )  # [P, steps]
    done = data["next", "done"].squeeze(-1)  # [P, steps]
    running = (done.cumsum(1) - done.long()) == 0  # the step that ends an episode counts
    reward = (data["next", "reward"].squeeze(-1) * running).sum(1)
    arrived = ((data["next", "outcome"].squeeze(-1) == ARRIVED) & running).any(1)
    distance = (data["next", "position"] - env.goal).norm(dim=-1)
    closest = distance.masked_fill(~running, math.inf).min(1).values
    rank = torch.where(arrived, reward, reward - distance_weight * closest)
    return {"return": reward, "arrived": arrived, "rank": rank}


def cross_entropy_search(
    env: MigrationEnv,
    settings: SearchSettings,
    initial: torch.Tensor | None = None,
    initial_std: float = 0.3,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> SearchResult:
    """The cross-entropy method over piecewise-linear schedules of ``env.task.t_max``.

    ``env`` holds ``settings.population`` agents, all released at the task's start at t = 0.
    The search starts from ``initial`` (a schedule ``[K', 2]``, e.g. a trained policy's actions;
    spread ``initial_std``) or, without it, from zero thrust with spread ``settings.init_std``.
    """
    if env.num_agents != settings.population:
        raise ValueError(
            f"env.num_agents={env.num_agents} must equal population={settings.population}"
        )
    if not 2 <= settings.elites <= settings.population:
        raise ValueError(f"elites={settings.elites} must lie in 2..population")
    task = env.task
    steps = math.ceil(task.t_max / task.dt - 1e-6)
    joints = max(2, math.ceil(task.t_max / settings.knot_spacing) + 1)
    generator = torch.Generator(device=env.device).manual_seed(settings.seed)
    mean = torch.zeros(joints, 2, device=env.device)
    std = torch.full((joints, 2), settings.init_std, device=env.device)
    if initial is not None:  # its actions at the knots' times, before tanh
        times = torch.linspace(0, steps - 1, joints, device=env.device).round().long()
        mean = torch.atanh(initial[times.clamp(max=len(initial) - 1)].clamp(-0.995, 0.995))
        std = torch.full_like(mean, initial_std)
    best_score, best_schedule, history = -math.inf, None, []
    kept = mean[None]  # candidates carried over from the last iteration (its elites)
    for iteration in range(settings.iterations):
        noise = torch.randn(settings.population, joints, 2, generator=generator, device=env.device)
        knots = mean + std * noise  # [P, J, 2]
        knots[: len(kept)] = kept  # the elites compete again, so the best is never lost
        schedules = schedule_from_knots(knots, steps)
        scores = score_schedules(env, schedules, settings.distance_weight)
        elite = scores["rank"].topk(settings.elites).indices
        w = settings.smoothing
        mean = (1 - w) * mean + w * knots[elite].mean(0)
        std = (1 - w) * std + w * knots[elite].std(0) + settings.min_std
        kept = knots[elite]
        top = int(elite[0])
        if scores["arrived"][top] and float(scores["return"][top]) > best_score:
            best_score, best_schedule = float(scores["return"][top]), schedules[top].clone()
        record = {
            "iteration": iteration,
            "best_return": float(scores["return"][top]),
            "elite_mean_return": float(scores["return"][elite].mean()),
            "arrived": int(scores["arrived"].sum()),
        }
        history.append(record)
        if progress is not None:
            progress(iteration, record)
    if best_schedule is None:
        raise RuntimeError(
            f"no schedule reached the goal in {settings.iterations} iterations; "
            "raise iterations or population"
        )
    return SearchResult(best_schedule, best_score, history)
