"""Turbulent Rayleigh-Benard convection (paper Sec. IV): schema, task and the paper's figures.

The flow is read from a recording of the lattice Boltzmann solver (Ra = 1e8, Pr = 0.71,
Gamma = 2; :mod:`migration.flows.rayleigh_benard`), produced on first use. Units of what the agent
sees: lengths in H; velocities and times, and with them everything in ``env``, in the unit that
``flow.units`` names: by default lattice units of a solver at Mach 0.1, the reading that makes
the paper's numbers consistent (the paper states none: a velocity unit of U / k = 10 sqrt(3) U
= 17.3 U, so that 0.02 is 0.35 U, and a time unit of k = 1 / (10 sqrt 3) = 0.0577 free-fall
times, with k = Mach / sqrt 3), ``flow.units=free_fall`` for free-fall units
(docs/rayleigh_benard.md, "Units of the task").
"""

from __future__ import annotations

from pathlib import Path

from migration.cases import Case
from migration.flows.rayleigh_benard import RecordedRayleighBenardConfig

# The paper's snapshots of its trajectory (Sec. IV, Fig-RB_trajectory), at its arrival t ~ 65.
PAPER_TIMES = (15.0, 30.0, 45.0, 65.0)


def figures(out: Path, evaluation, episodes: dict | None, failures: list = ()) -> list[Path]:
    """Fig-RB_trajectory (at the paper's times t = 15, 30, 45, 65, scaled to the trajectory's
    own arrival), -trajectory-compare, -energy-compare of the best-return release (of the test
    set: in the test recording) and, given the training episodes, Fig-RB-training with insets
    of the best and of two releases that failed in training: the first validation releases
    that failed (``failures``), else failed test releases."""
    from migration import plots  # matplotlib is imported only where figures are drawn

    best = evaluation.best
    smart, naive = evaluation.smart[best], evaluation.naive[best]
    flow, start, goal = evaluation.flow, evaluation.start, evaluation.goal
    times = plots.snapshot_times(float(smart["time"][-1]), PAPER_TIMES)
    drawn = {
        "Fig-RB_trajectory": plots.figure_trajectory(
            flow, smart, start, goal, temperature=True, times=times
        ),
        "Fig-RB_trajectory-compare": plots.figure_trajectory_compare(
            flow, smart, naive, start, goal
        ),
        "Fig-RB-energy-compare": plots.figure_energy_compare(smart, naive),
    }
    if episodes is not None:
        insets = {
            f"failure {i + 1} ({ep['outcome']}, {ep['frames']} frames)": ep
            for i, ep in enumerate(failures[:2])
        }
        tested = [ep for ep in evaluation.smart if not ep["arrived"]][: 2 - len(insets)]
        for ep in tested:
            insets[f"failure {len(insets) + 1} ({ep['outcome']}, test)"] = ep
        insets[f"best (return {smart['return']:.1f})"] = smart
        drawn["Fig-RB-training"] = plots.figure_training(episodes, insets=insets, flow=flow)
    return plots.save_figures(out, drawn)


CASE = Case(
    name="rayleigh_benard",
    schema=RecordedRayleighBenardConfig,
    defaults={
        # The paper's task (Sec. IV): from the top-right corner (2, 1) to (0.25, 0.8), each
        # component of u_propel bounded by 0.02 (0.35 U in lattice units at Mach 0.1); a
        # decision every dt 0.5 moves an agent at most 0.036 H, under delta_0; t_max 150 = 8.7
        # free-fall times, twice the paper's arrival at t ~ 65; training releases into the
        # first 2500 time units (144 free-fall times) of the default recording. The position
        # follows dx/dt = u_agent by 4 midpoint steps of 0.125 a decision (at most 0.009 H
        # each, under half the thermal boundary layer of 0.02 H), where the paper's one
        # explicit step moves up to 0.036 H: halving them changes no test metric of a trained
        # policy (docs/rayleigh_benard.md, "The agent's kinematics").
        "env": {
            "start": [2.0, 1.0],
            "goal": [0.25, 0.8],
            "propel_max": 0.02,
            "dt": 0.5,
            "integrator": "midpoint",
            "substeps": 4,
            "t_max": 150.0,
            "time_bonus": 0.25,
            "random_start_time": 0.0,
            "release_time_span": 2500.0,
        },
        # validation: 32 releases after the flow time training reads (2650-3314); test: 20
        # releases 174 time units apart (t_max 150: no two read the same flow time) over a
        # second recording, of flow.seed 1 (migration.splits)
        "eval": {"validation_episodes": 32, "test_episodes": 20, "test_flow_seed": 1},
        "solved": {"min_success_rate": 0.5, "max_energy_ratio": 1 / 3, "max_arrival_time": 150.0},
    },
    figures=figures,
)
