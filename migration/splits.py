"""The three disjoint sets of episodes of every task: training, validation and test.

- *training*: the training environment's releases (``env.*``: the exploring starts, the release
  times ``[0, env.release_time_span)`` of a recorded flow, the drawn origins and destinations);
- *validation*: the periodic evaluations of training; ``best.pt`` and ``solved.pt`` are chosen
  on it, and only on it;
- *test*: read once, after training, by the final evaluation (``eval/metrics.json``), never
  during training.

Which episodes each set holds depends on what varies in the task:

========================  ===========================================  ==========================
task                      validation                                   test
========================  ===========================================  ==========================
origin-destination pairs  ``eval.validation_episodes`` pairs drawn     ``eval.pairs`` pairs
(``env.start_box``,       with the seed ``eval.pairs_seed + 1``        drawn with
``env.goal_box``)                                                      ``eval.pairs_seed``
a recorded flow           ``eval.validation_episodes`` releases over   ``eval.test_episodes``
(``flow.time_span``)      ``[span + t_max, duration - t_max]`` of the  releases at least
                          training recording: no training episode      ``t_max`` apart over a
                          reads that flow time                         second recording, its
                                                                       ``flow.seed`` set to
                                                                       ``eval.test_flow_seed``
other flows (the double   ``env.start`` and ``validation_episodes-1``  ``env.start`` and
gyre, a live flow)        starts uniform in the square of side         ``test_episodes - 1``
                          ``eval.start_square`` at ``env.start``,      starts of the seed
                          drawn with ``eval.validation_seed``, at      ``eval.test_seed``; and
                          flow time 0                                  ``eval.test_phases``
                                                                       releases from
                                                                       ``env.start`` over one
                                                                       period of the flow
========================  ===========================================  ==========================

Episode 0 of the validation and test sets of the last kind is the paper's start (``env.start``
at flow time 0). The sets' sizes and seeds are checked to keep them disjoint before any work
(:func:`migration.schema.validate`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

VALIDATION, TEST, TEST_PHASES = "validation", "test", "test_phases"


@dataclass(frozen=True)
class EpisodeSet:
    """The releases of one set: episode k starts at ``starts[k]`` heading for ``goals[k]`` and
    reads the flow from ``release_times[k]`` on (its own clock starts at 0)."""

    name: str
    release_times: torch.Tensor  # [K] flow-time offsets
    starts: torch.Tensor | None = None  # [K, 2]; None: env.start for every episode
    goals: torch.Tensor | None = None  # [K, 2]; None: env.goal for every episode

    def __len__(self) -> int:
        return len(self.release_times)


def is_recorded(cfg: Any) -> bool:
    """Whether the run's flow is a recording of finite span (its sets vary in flow time)."""
    return getattr(cfg.flow, "time_span", None) is not None


def has_pairs(cfg: Any) -> bool:
    """Whether the task draws its origins and destinations from boxes."""
    return cfg.env.start_box is not None or cfg.env.goal_box is not None


def validation_set(cfg: Any, domain: tuple[float, float]) -> EpisodeSet:
    """The episodes of the periodic evaluations (module docstring)."""
    count = cfg.eval.validation_episodes
    if has_pairs(cfg):
        starts, goals = pairs(cfg, domain, count, cfg.eval.pairs_seed + 1)
        return EpisodeSet(VALIDATION, torch.zeros(count), starts, goals)
    if is_recorded(cfg):
        earliest, latest = validation_window(cfg)
        return EpisodeSet(VALIDATION, torch.linspace(earliest, latest, count))
    starts = starts_near(cfg, domain, count, cfg.eval.validation_seed)
    return EpisodeSet(VALIDATION, torch.zeros(count), starts)


def test_sets(cfg: Any, domain: tuple[float, float], period: float | None) -> list[EpisodeSet]:
    """The test set, and for a time-periodic flow without recording also its releases over one
    period from ``env.start`` (``eval.test_phases`` of them; reported, not judged on)."""
    if cfg.eval.pairs > 0:
        starts, goals = pairs(cfg, domain, cfg.eval.pairs, cfg.eval.pairs_seed)
        return [EpisodeSet(TEST, torch.zeros(cfg.eval.pairs), starts, goals)]
    count = cfg.eval.test_episodes
    if is_recorded(cfg):
        return [EpisodeSet(TEST, test_release_times(cfg))]
    sets = [
        EpisodeSet(TEST, torch.zeros(count), starts_near(cfg, domain, count, cfg.eval.test_seed))
    ]
    if period is not None and cfg.eval.test_phases > 0:
        phases = torch.arange(cfg.eval.test_phases) * (period / cfg.eval.test_phases)  # [P]
        sets.append(EpisodeSet(TEST_PHASES, phases))
    return sets


def starts_near(cfg: Any, domain: tuple[float, float], count: int, seed: int) -> torch.Tensor:
    """``env.start`` and ``count - 1`` points ``[count, 2]`` uniform in the square of side
    ``eval.start_square`` centred on it and moved inside the domain (at the paper's corner
    (2, 1): ``[1.95, 2) x [0.95, 1)``), from a generator of their own seeded with ``seed``."""
    start = torch.tensor(cfg.env.start, dtype=torch.float32)  # [2]
    side = cfg.eval.start_square
    corner = (start - side / 2).clamp(min=torch.zeros(2), max=torch.tensor(domain) - side)
    generator = torch.Generator().manual_seed(seed)
    drawn = corner + side * torch.rand(count - 1, 2, generator=generator)  # [count - 1, 2]
    return torch.cat([start[None], drawn])


def pairs(
    cfg: Any, domain: tuple[float, float], count: int, seed: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` fixed origin-destination pairs, starts and goals ``[count, 2]``, uniform in
    :func:`pair_boxes`, from a generator of their own seeded with ``seed``: the same pairs for
    every run and training seed, and apart from the draws of training."""
    generator = torch.Generator().manual_seed(seed)
    points = []
    for box in pair_boxes(cfg, domain):
        low, high = torch.tensor(box[:2]), torch.tensor(box[2:])  # [2], [2]
        points.append(low + torch.rand(count, 2, generator=generator) * (high - low))
    return points[0], points[1]


def pair_boxes(cfg: Any, domain: tuple[float, float]) -> tuple[list[float], list[float]]:
    """The boxes ``[x0, y0, x1, y1]`` of origins and destinations: ``env.start_box`` and
    ``env.goal_box``, else the right and the left half of the domain (the paper's)."""
    length, height = domain
    start_box = cfg.env.start_box or [length / 2, 0.0, length, height]
    goal_box = cfg.env.goal_box or [0.0, 0.0, length / 2, height]
    return list(start_box), list(goal_box)


def validation_window(cfg: Any) -> tuple[float, float]:
    """The earliest and latest validation release of a recorded flow: from the last flow time
    a training episode reads (a release before ``release_time_span``, for ``t_max``), a gap of
    ``t_max`` after the training releases, to the last release that ends inside the
    recording."""
    duration, t_max = cfg.flow.time_span, cfg.env.t_max
    return cfg.env.release_time_span + t_max, duration - t_max


def test_release_times(cfg: Any) -> torch.Tensor:
    """``eval.test_episodes`` release times ``[K]`` spread evenly over the test recording,
    ``[0, duration - t_max]``: the schema keeps them ``t_max`` or more apart, so that no two
    test episodes read the same flow time."""
    latest = cfg.flow.time_span - cfg.env.t_max
    return torch.linspace(0.0, latest, cfg.eval.test_episodes)


def max_test_episodes(cfg: Any) -> int:
    """The most test releases of a recorded flow that fit ``t_max`` apart."""
    return int((cfg.flow.time_span - cfg.env.t_max) // cfg.env.t_max) + 1


def independent_releases(release_times: torch.Tensor, t_max: float) -> int:
    """How many of the releases read disjoint windows of flow time ``[t, t + t_max)``: the
    greedy count from the earliest (the largest such subset)."""
    count, end = 0, -float("inf")
    for t in sorted(release_times.tolist()):
        if t >= end:
            count, end = count + 1, t + t_max
    return count


def test_flow_config(cfg: Any) -> Any:
    """The flow config of the test set: the run's, with ``flow.seed`` set to
    ``eval.test_flow_seed`` where it is set (a fresh realisation of a recorded or live flow,
    found or produced by its own key), else the run's own."""
    if cfg.eval.test_flow_seed is None:
        return cfg.flow
    changes = {"seed": cfg.eval.test_flow_seed}
    if hasattr(cfg.flow, "recording_path"):  # a given file is the training realisation's
        changes["recording_path"] = None
    return dataclasses.replace(cfg.flow, **changes)
