"""The unsteady double gyre (paper Sec. III): schema, task and the paper's figures."""

from __future__ import annotations

from pathlib import Path

from migration.cases import Case
from migration.flows.double_gyre import DoubleGyreConfig


def figures(out: Path, evaluation, episodes: dict | None, failures: list = ()) -> list[Path]:
    """Fig-DG_trajectory, -trajectory-compare, -energy-compare, _trajectory_with_prop_velocity
    of episode 0 (of the test set: the paper's start at flow time 0) and, given the training
    episodes (``logs.read_episodes``), Fig-DG-training."""
    from migration import plots  # matplotlib is imported only where figures are drawn

    smart, naive = evaluation.smart[0], evaluation.naive[0]
    flow = evaluation.flow
    start, goal = tuple(smart["start"].tolist()), tuple(smart["goal"].tolist())
    drawn = {
        "Fig-DG_trajectory": plots.figure_trajectory(flow, smart, start, goal),
        "Fig-DG-trajectory-compare": plots.figure_trajectory_compare(
            flow, smart, naive, start, goal
        ),
        "Fig-DG-energy-compare": plots.figure_energy_compare(smart, naive),
        "Fig-DG_trajectory_with_prop_velocity": plots.figure_trajectory(
            flow, smart, start, goal, propulsion=True
        ),
    }
    if episodes is not None:
        drawn["Fig-DG-training"] = plots.figure_training(episodes)
    return plots.save_figures(out, drawn)


CASE = Case(
    name="double_gyre",
    schema=DoubleGyreConfig,
    # The paper's task (Sec. III): from the top-right corner to (0.25, 0.8), |u_propel,i| <= 0.1;
    # dt and t_max are not stated in the paper (docs/choices.md).
    defaults={
        "env": {
            "start": [2.0, 1.0],
            "goal": [0.25, 0.8],
            "propel_max": 0.1,
            "dt": 0.1,
            "t_max": 20.0,
        },
        # an evaluation after every 4 collector batches of the default 128 agents x 10 steps, of
        # the policy after every 8 of their 320 updates (40 policies in one rollout of 40
        # agents): the first policy to meet the bar is not missed (docs/choices.md)
        "train": {"eval_every_frames": 5120, "eval_snapshot_every": 8},
    },
    figures=figures,
)
