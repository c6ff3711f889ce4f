"""The paper's double-gyre figures, drawn from trajectories and the training log."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from migration.atomic import savefig_atomic  # noqa: E402
from migration.flows.base import Flow  # noqa: E402

Trajectory = dict[str, Any]  # as returned by migration.evaluate.rollout_smart / naive_trajectory


def flow_grid(flow: Flow, t: float, nx: int = 32) -> tuple[np.ndarray, ...]:
    """Flow velocity on a regular grid at time t: X, Y, U, V, each ``[ny, nx]``."""
    ny = max(2, round(nx * flow.height / flow.length))
    xs = torch.linspace(0, flow.length, nx)
    ys = torch.linspace(0, flow.height, ny)
    Y, X = torch.meshgrid(ys, xs, indexing="ij")
    pos = torch.stack([X.flatten(), Y.flatten()], -1)
    with torch.no_grad():
        u = flow.velocity(pos, torch.full((pos.shape[0],), float(t))).reshape(ny, nx, 2)
    return X.numpy(), Y.numpy(), u[..., 0].numpy(), u[..., 1].numpy()


def _frame(ax, flow: Flow, start, goal) -> None:
    ax.plot(*start, "s", color="tab:blue", ms=9, zorder=5, label="start")
    ax.plot(*goal, "*", color="tab:red", ms=14, zorder=5, label="goal")
    ax.set_xlim(0, flow.length)
    ax.set_ylim(0, flow.height)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def _quiver(ax, flow: Flow, t: float, vmax: float):
    X, Y, U, V = flow_grid(flow, t, nx=28)
    speed = np.hypot(U, V)
    return ax.quiver(X, Y, U, V, speed, cmap="viridis", clim=(0, vmax), scale=6, width=0.004)


def snapshot_times(arrival: float) -> list[float]:
    """Four instants along a trajectory, the paper's 2.2, 4.2, 6.7, 8.2 rescaled to ``arrival``."""
    return [arrival * f / 8.2 for f in (2.2, 4.2, 6.7, 8.2)]


def _index_at(traj: Trajectory, t: float) -> int:
    return int(np.searchsorted(traj["time"].numpy(), t - 1e-9).clip(0, len(traj["time"]) - 1))


def figure_trajectory(flow: Flow, smart: Trajectory, start, goal, propulsion: bool = False):
    """Trajectory over the flow field at four times (Fig-DG_trajectory); with ``propulsion``,
    the propulsion vector at the agent as a black arrow (Fig-DG_trajectory_with_prop_velocity)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), constrained_layout=True)
    pos = smart["position"].numpy()
    times = snapshot_times(float(smart["time"][-1]))
    vmax = flow.max_speed
    for ax, t, label in zip(axes.flat, times, "abcd", strict=True):
        k = _index_at(smart, t)
        q = _quiver(ax, flow, t, vmax)
        ax.plot(pos[: k + 1, 0], pos[: k + 1, 1], "k:", lw=2)
        ax.plot(*pos[k], "o", color="k", ms=5)
        if propulsion and k < len(smart["propel_velocity"]):
            p = smart["propel_velocity"][k].numpy()
            ax.quiver(*pos[k], *p, color="k", scale=1.2, width=0.008, zorder=6)
        _frame(ax, flow, start, goal)
        ax.set_title(f"({label}) t = {t:.1f}")
    fig.colorbar(q, ax=axes, label="|u_fluid|", shrink=0.8)
    return fig


def _speed_line(ax, traj: Trajectory, norm):
    pos = traj["position"].numpy()
    speed = (traj["fluid_velocity"] + traj["propel_velocity"]).norm(dim=-1).numpy()
    segments = np.stack([pos[:-1], pos[1:]], axis=1)
    lines = LineCollection(segments, cmap="plasma", norm=norm, linewidths=3)
    lines.set_array(speed)
    ax.add_collection(lines)
    return lines


def figure_trajectory_compare(flow: Flow, smart: Trajectory, naive: Trajectory, start, goal):
    """Naive and smart trajectories coloured by |u_agent| (Fig-DG-trajectory-compare)."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), constrained_layout=True)
    speeds = [
        (tr["fluid_velocity"] + tr["propel_velocity"]).norm(dim=-1).max() for tr in (smart, naive)
    ]
    norm = plt.Normalize(0, float(max(speeds)))
    for ax, traj, title in zip(axes, (naive, smart), ("(a) naive", "(b) smart"), strict=True):
        lines = _speed_line(ax, traj, norm)
        _frame(ax, flow, start, goal)
        ax.set_title(title)
    fig.colorbar(lines, ax=axes, label="|u_agent|")
    return fig


def figure_energy_compare(smart: Trajectory, naive: Trajectory):
    """Cumulative E_propel and E_total of both agents (Fig-DG-energy-compare)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for ax, key, label in zip(axes, ("E_propel", "E_total"), ("(a)", "(b)"), strict=True):
        ax.plot(naive["time"], naive[key], label="naive", color="tab:gray", lw=2)
        ax.plot(smart["time"], smart[key], label="smart", color="tab:blue", lw=2)
        ax.set_xlabel("t")
        ax.set_ylabel(key)
        ax.set_title(f"{label} {key}")
        ax.legend()
    return fig


def read_episodes(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    return {
        "frame": np.array([int(r["frame"]) for r in rows]),
        "return": np.array([float(r["return"]) for r in rows]),
        "released_at_start": np.array([r["released_at_start"] == "1" for r in rows], dtype=bool),
    }


def moving_average(values: np.ndarray, window: int = 100) -> np.ndarray:
    """Mean of the last ``window`` values (fewer at the beginning)."""
    cumsum = np.concatenate([[0.0], np.cumsum(values)])
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (cumsum[idx] - cumsum[lo]) / (idx - lo)


def figure_training(episodes: dict[str, np.ndarray], window: int = 100):
    """Episode returns against env frames with the moving average (Fig-DG-training).

    Episodes released at the task's start are blue; those from random release points (the
    exploring starts of training) are light grey.
    """
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    at_start = episodes["released_at_start"]
    frame, ret = episodes["frame"], episodes["return"]
    ax.plot(frame[~at_start], ret[~at_start], ".", color="0.8", ms=2, label="random release")
    ax.plot(frame[at_start], ret[at_start], ".", color="tab:blue", ms=3, label="from start")
    if at_start.any():
        avg = moving_average(ret[at_start], window)
        ax.plot(frame[at_start], avg, color="tab:orange", lw=2, label=f"{window}-episode mean")
    ax.set_xlabel("environment frames")
    ax.set_ylabel("episode return")
    ax.legend(loc="lower right")
    return fig


def write_double_gyre_figures(
    out: Path, flow: Flow, smart: Trajectory, naive: Trajectory, episodes_csv: Path | None, cfg
) -> list[Path]:
    """The paper's double-gyre figures into ``out``; returns their paths.

    The training curve needs ``episodes_csv`` (a run's ``episodes.csv``); without it, or
    before the file exists, the other four are drawn.
    """
    start, goal = tuple(cfg.env.start), tuple(cfg.env.goal)
    figures = {
        "Fig-DG_trajectory.png": figure_trajectory(flow, smart, start, goal),
        "Fig-DG-trajectory-compare.png": figure_trajectory_compare(flow, smart, naive, start, goal),
        "Fig-DG-energy-compare.png": figure_energy_compare(smart, naive),
        "Fig-DG_trajectory_with_prop_velocity.png": figure_trajectory(
            flow, smart, start, goal, propulsion=True
        ),
    }
    if episodes_csv is not None and Path(episodes_csv).is_file():
        figures["Fig-DG-training.png"] = figure_training(read_episodes(episodes_csv))
    paths = []
    for name, fig in figures.items():
        paths.append(savefig_atomic(Path(out) / name, fig, dpi=120))
        plt.close(fig)
    return paths
