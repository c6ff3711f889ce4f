"""Figures of trajectories, energies and training curves; each flow's case composes its own."""

from __future__ import annotations

import math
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

Trajectory = dict[str, Any]  # as returned by migration.rollouts.rollout_smart / naive_trajectory


def _grid_points(flow: Flow, nx: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """X, Y ``[ny, nx]`` of a regular grid over the domain and the points ``[ny nx, 2]``."""
    ny = max(2, round(nx * flow.height / flow.length))
    xs = torch.linspace(0, flow.length, nx)
    ys = torch.linspace(0, flow.height, ny)
    Y, X = torch.meshgrid(ys, xs, indexing="ij")
    return X, Y, torch.stack([X.flatten(), Y.flatten()], -1)


def flow_grid(flow: Flow, t: float, nx: int = 32) -> tuple[np.ndarray, ...]:
    """Flow velocity on a regular grid at flow time t: X, Y, U, V, each ``[ny, nx]``."""
    X, Y, pos = _grid_points(flow, nx)
    with torch.no_grad():
        u = flow.velocity(pos, torch.full((pos.shape[0],), float(t))).reshape(*X.shape, 2)
    return X.numpy(), Y.numpy(), u[..., 0].numpy(), u[..., 1].numpy()


def temperature_grid(flow: Flow, t: float, nx: int = 128) -> tuple[np.ndarray, ...]:
    """Fluid temperature on a regular grid at flow time t: X, Y, T, each ``[ny, nx]``."""
    X, Y, pos = _grid_points(flow, nx)
    with torch.no_grad():
        temp = flow.temperature(pos, torch.full((pos.shape[0],), float(t))).reshape(X.shape)
    return X.numpy(), Y.numpy(), temp.numpy()


def draw_domain(ax, flow: Flow, start, goal, legend: bool = False) -> None:
    ax.plot(*start, "s", color="tab:blue", ms=9, zorder=5, label="start", linestyle="none")
    ax.plot(*goal, "*", color="tab:red", ms=14, zorder=5, label="goal", linestyle="none")
    if legend:
        ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    ax.set_xlim(0, flow.length)
    ax.set_ylim(0, flow.height)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def draw_flow_vectors(ax, flow: Flow, t: float, vmax: float):
    """Velocity vectors coloured by speed; returns the mappable of the colour bar."""
    X, Y, U, V = flow_grid(flow, t, nx=28)
    speed = np.hypot(U, V)
    scale = 6 * vmax / (math.pi * 0.1 * math.hypot(1, 1.5))  # the double gyre's length at A=0.1
    return ax.quiver(X, Y, U, V, speed, cmap="viridis", clim=(0, vmax), scale=scale, width=0.004)


def _temperature_and_vectors(ax, flow: Flow, t: float, vmax: float):
    """Temperature contours with black velocity vectors; returns the contours' mappable."""
    X, Y, T = temperature_grid(flow, t)
    contours = ax.contourf(X, Y, T, levels=np.linspace(-0.5, 0.5, 21), cmap="coolwarm")
    X, Y, U, V = flow_grid(flow, t, nx=36)
    ax.quiver(X, Y, U, V, color="k", scale=12 * vmax, width=0.003, alpha=0.7)
    return contours


def snapshot_times(arrival: float, paper: tuple[float, ...] = (2.2, 4.2, 6.7, 8.2)) -> list[float]:
    """Instants along a trajectory: the paper's (by default the double gyre's 2.2, 4.2, 6.7,
    8.2, of its arrival at 8.2) rescaled from the paper's arrival, the last, to ``arrival``."""
    return [arrival * f / paper[-1] for f in paper]


def _index_at(traj: Trajectory, t: float) -> int:
    return int(np.searchsorted(traj["time"].numpy(), t - 1e-9).clip(0, len(traj["time"]) - 1))


def figure_trajectory(
    flow: Flow,
    smart: Trajectory,
    start,
    goal,
    propulsion: bool = False,
    temperature: bool = False,
    times: list[float] | None = None,
):
    """Trajectory over the flow field at four times (Fig-DG_trajectory); with ``propulsion``,
    the propulsion vector at the agent as a black arrow (Fig-DG_trajectory_with_prop_velocity);
    with ``temperature``, over temperature contours and velocity vectors (Fig-RB_trajectory).

    ``times`` are the agent's own times (default: :func:`snapshot_times`); the flow is drawn at
    the flow time ``release_time + t`` of the trajectory.
    """
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), constrained_layout=True)
    pos = smart["position"].numpy()
    times = times or snapshot_times(float(smart["time"][-1]))
    vmax = flow.max_speed
    background = _temperature_and_vectors if temperature else draw_flow_vectors
    for ax, t, label in zip(axes.flat, times, "abcd", strict=True):
        k = _index_at(smart, t)
        q = background(ax, flow, smart.get("release_time", 0.0) + t, vmax)
        ax.plot(pos[: k + 1, 0], pos[: k + 1, 1], "k:", lw=2, label="trajectory")
        ax.plot(*pos[k], "o", color="k", ms=5, label="agent", linestyle="none")
        if propulsion and k < len(smart["propel_velocity"]):
            p = smart["propel_velocity"][k].numpy()
            ax.quiver(*pos[k], *p, color="k", scale=1.2, width=0.008, zorder=6)
        draw_domain(ax, flow, start, goal, legend=label == "a")
        ax.set_title(f"({label}) t = {t:.1f}")
    fig.colorbar(q, ax=axes, label="T" if temperature else "|u_fluid|", shrink=0.8)
    return fig


def _speed_line(ax, traj: Trajectory, norm=None):
    """The trajectory coloured by |u_agent|, on ``norm`` (default: from 0 to its own top speed)."""
    pos = traj["position"].numpy()
    speed = (traj["fluid_velocity"] + traj["propel_velocity"]).norm(dim=-1).numpy()  # [T]
    segments = np.stack([pos[:-1], pos[1:]], axis=1)
    if norm is None:
        norm = plt.Normalize(0, float(speed.max()))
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
        draw_domain(ax, flow, start, goal, legend=title.startswith("(a)"))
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


def moving_average(values: np.ndarray, window: int = 100) -> np.ndarray:
    """Mean of the last ``window`` values (fewer at the beginning)."""
    cumsum = np.concatenate([[0.0], np.cumsum(values)])
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (cumsum[idx] - cumsum[lo]) / (idx - lo)


def figure_training(
    episodes: dict[str, np.ndarray],
    window: int = 100,
    insets: dict[str, Trajectory] | None = None,
    flow: Flow | None = None,
):
    """Episode returns against env frames with the moving average (Fig-DG-training).

    Episodes released at the task's start are blue; those from random release points (the
    exploring starts of training) are light grey. ``insets`` (title -> trajectory, with
    ``flow`` for the domain) are drawn as small panels above the curve (Fig-RB-training).
    """
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for i, (title, traj) in enumerate((insets or {}).items()):
        inset = ax.inset_axes([0.02 + 0.33 * i, 0.62, 0.3, 0.36])
        pos = traj["position"].numpy()
        inset.plot(pos[:, 0], pos[:, 1], "k-", lw=1)
        inset.set_xlim(0, flow.length)
        inset.set_ylim(0, flow.height)
        inset.set_xticks([])
        inset.set_yticks([])
        inset.set_title(title, fontsize=7)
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


def save_figures(out: Path, figures: dict[str, Any], dpi: int = 120) -> list[Path]:
    """Save each figure as ``out/<name>.png`` (atomically), close it; return the paths."""
    paths = []
    for name, fig in figures.items():
        paths.append(savefig_atomic(Path(out) / f"{name}.png", fig, dpi=dpi))
        plt.close(fig)
    return paths


# ------------------------------------------------------------------ origin-destination pairs
def example_pairs(ratios: list[float | None], count: int = 3) -> list[int]:
    """``count`` typical pairs: of those that arrived, the ones nearest the quartiles and the
    median of the energy ratio (``ratios``, None where the agent did not arrive), then others."""
    arrived = sorted((r, i) for i, r in enumerate(ratios) if r is not None)
    chosen: list[int] = []
    for q in np.linspace(0.25, 0.75, count) if arrived else []:
        i = arrived[round(q * (len(arrived) - 1))][1]
        if i not in chosen:
            chosen.append(i)
    chosen += [i for i in range(len(ratios)) if i not in chosen]
    return chosen[:count]


def figure_pairs_examples(
    flow: Flow, smart: list[Trajectory], naive: list[Trajectory], examples: list[int]
):
    """Three origin-destination pairs (Fig-traj_and_ecompare): (a)-(c) the smart trajectory,
    coloured by |u_agent|, and the naive one over the flow at the release; (d)-(f) the
    cumulative E_propel of both."""
    fig, axes = plt.subplots(
        2, len(examples), figsize=(5 * len(examples), 5.2), squeeze=False, constrained_layout=True
    )
    norm = plt.Normalize(0, float(max(s["fluid_velocity"].norm(dim=-1).max() for s in smart)))
    letters = "abcdefghijkl"
    for col, i in enumerate(examples):
        top, bottom = axes[0, col], axes[1, col]
        draw_flow_vectors(top, flow, smart[i].get("release_time", 0.0), flow.max_speed).set_alpha(
            0.35
        )
        lines = _speed_line(top, smart[i], norm)
        pos = naive[i]["position"].numpy()
        top.plot(pos[:, 0], pos[:, 1], "--", color="tab:gray", lw=1.5, label="naive")
        draw_domain(
            top, flow, smart[i]["start"].tolist(), smart[i]["goal"].tolist(), legend=col == 0
        )
        top.set_title(f"({letters[col]}) pair {i}: {smart[i]['outcome']}")
        for traj, label, color in ((naive[i], "naive", "tab:gray"), (smart[i], "smart", "k")):
            bottom.plot(traj["time"], traj["E_propel"], label=label, color=color, lw=2)
        bottom.set_xlabel("t")
        bottom.set_ylabel("E_propel")
        bottom.set_title(f"({letters[len(examples) + col]}) pair {i}")
        bottom.legend()
    fig.colorbar(lines, ax=axes[0].tolist(), label="|u_agent|", shrink=0.8)
    return fig


def figure_pairs_distribution(smart: list[Trajectory], ratios: list[float | None]):
    """Over every pair: (a) the energy ratios E_propel smart / naive of the pairs that arrived,
    (b) their arrival times; the title gives the success rate."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    arrived = [r for r in ratios if r is not None]
    times = [float(ep["time"][-1]) for ep, r in zip(smart, ratios, strict=True) if r is not None]
    if arrived:
        axes[0].hist(arrived, bins=20, color="tab:blue")
        axes[0].axvline(float(np.median(arrived)), color="k", ls="--", label="median")
        axes[0].axvline(1.0, color="tab:red", ls=":", label="naive")
        axes[0].legend()
        axes[1].hist(times, bins=20, color="tab:green")
    axes[0].set_xlabel("E_propel smart / naive")
    axes[1].set_xlabel("arrival time")
    for ax, label in zip(axes, "ab", strict=True):
        ax.set_ylabel("pairs")
        ax.set_title(f"({label})")
    fig.suptitle(f"{len(arrived)} of {len(smart)} pairs arrived")
    return fig


def pairs_figures(
    flow: Flow, smart: list[Trajectory], naive: list[Trajectory], ratios: list[float | None]
) -> dict[str, Any]:
    """The figures of an evaluation over origin-destination pairs, by name."""
    return {
        "Fig-traj_and_ecompare": figure_pairs_examples(flow, smart, naive, example_pairs(ratios)),
        "Fig-pairs-distribution": figure_pairs_distribution(smart, ratios),
    }


# ------------------------------------------------------------------------------ sweeps
def figure_trajectory_grid(panels: list[tuple]):
    """A trajectory per panel ``(title, flow, trajectory, start, goal)``, coloured by
    |u_agent| (the paper's Fig-DG-variousA), each panel on its own colour scale: the swept
    flows' speeds differ a hundredfold (A = 0.01 to 1), and one scale would flatten all but the
    fastest."""
    count = max(len(panels), 1)
    cols = min(count, 3)
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.6 * cols, 2.9 * rows), squeeze=False, constrained_layout=True
    )
    for ax, (title, flow, traj, start, goal), letter in zip(
        axes.flat, panels, "abcdefghijklmnopqrstuvwxyz", strict=False
    ):
        lines = _speed_line(ax, traj)  # its own colour scale
        draw_domain(ax, flow, start, goal, legend=letter == "a")
        ax.set_title(f"({letter}) {title}", fontsize=9)
        fig.colorbar(lines, ax=ax, label="|u_agent|", shrink=0.9)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    return fig


def figure_sweep_energy_ratio(
    rows: list[dict[str, Any]], groups: list[dict[str, Any]], keys: list[str], values: list
):
    """The energy ratio (each job's median over its releases) against the swept value: each
    seed as a grey dot, the IQM over the seeds with its bootstrap confidence interval, and a
    red cross at zero for a value where no job arrived.

    ``values`` are the groups' values of a single swept key as numbers (None otherwise): then
    they are the x axis (logarithmic where they span a factor of 10 or more); otherwise each
    combination of the keys is a category.
    """
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    panel = ("energy_ratio_median", "energy_ratio_iqm", "E_propel smart / naive")
    _sweep_panel(ax, rows, groups, keys, values, *panel, "IQM over seeds, 95 % CI")
    ax.axhline(1.0, color="tab:red", ls=":", label="naive agent")
    ax.legend(fontsize=8)
    return fig


def figure_sweep_by_value(
    rows: list[dict[str, Any]],
    groups: list[dict[str, Any]],
    keys: list[str],
    values: list,
    panels: list[tuple[str, str, str]],
):
    """One panel per ``(job column, group statistic, label)`` of ``panels`` against the swept
    value, as :func:`figure_sweep_energy_ratio` draws the energy ratio (Fig-sweep-by-value:
    the energy ratio, arrival time and success against the unit of ``rb_units``)."""
    fig, axes = plt.subplots(
        1, len(panels), figsize=(5 * len(panels), 4), squeeze=False, constrained_layout=True
    )
    for ax, panel, letter in zip(axes[0], panels, "abcdefgh", strict=False):
        _sweep_panel(ax, rows, groups, keys, values, *panel, "over seeds, 95 % CI")
        ax.set_title(f"({letter})")
    axes[0, 0].legend(fontsize=8)
    return fig


def _sweep_panel(ax, rows, groups, keys, values, column, statistic, ylabel, label) -> None:
    """Each job's ``column`` as a grey dot and the groups' ``statistic`` with its interval
    (``<statistic>_ci_low``, ``_ci_high``) against the swept value (numbers, or categories:
    :func:`figure_sweep_energy_ratio`); a red cross at zero where a group has no value."""
    labels = [", ".join(str(g[k]) for k in keys) or "all" for g in groups]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    x = np.array(values, dtype=float) if numeric else np.arange(len(groups), dtype=float)
    position = dict(zip(labels, x, strict=True))
    for row in rows:
        at = ", ".join(str(row[k]) for k in keys) or "all"
        if row[column] is not None and at in position:
            ax.plot(position[at], row[column], "o", color="0.6", ms=4)
    has = np.array([g[statistic] is not None for g in groups], dtype=bool)
    if has.any():
        mid, low, high = (
            np.array([g[f"{statistic}{end}"] for g, h in zip(groups, has, strict=True) if h])
            for end in ("", "_ci_low", "_ci_high")
        )
        ax.errorbar(  # categories are not joined by lines: nothing lies between them
            x[has], mid, yerr=[mid - low, high - mid], fmt="s-" if numeric else "s",
            color="tab:blue", capsize=4, label=label,
        )  # fmt: skip
    if not has.all():  # a value where no job arrived has no value: marked, not dropped
        xs = x[~has]
        ax.plot(xs, np.zeros_like(xs), "x", color="tab:red", ms=9, mew=2, label="no job arrived")
    ax.plot([], [], "o", color="0.6", ms=4, label="a seed")
    if numeric and len(x) and x.min() > 0 and x.max() >= 10 * x.min():
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(x, labels, rotation=20)
    ax.set_xlabel(", ".join(keys) or "job")
    ax.set_ylabel(ylabel)


def figure_sweep_training(curves: dict[str, list[dict[str, np.ndarray]]], window: int = 100):
    """Training returns of every job of a sweep (Fig-RB-training_withT): per job, the
    ``window``-episode mean of the returns of the episodes released at the task's start (all
    episodes where none was) against env frames, coloured by the swept value."""
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for colour, (label, runs) in zip(plt.cm.tab10.colors, curves.items(), strict=False):
        for i, episodes in enumerate(runs):
            chosen = episodes["released_at_start"]
            chosen = chosen if chosen.any() else np.ones_like(chosen)
            frame, ret = episodes["frame"][chosen], episodes["return"][chosen]
            if len(ret):
                average = moving_average(ret, window)
                ax.plot(frame, average, color=colour, lw=1.5, label=label if i == 0 else None)
    ax.set_xlabel("environment frames")
    ax.set_ylabel(f"episode return, {window}-episode mean")
    ax.legend(loc="lower right", fontsize=8)
    return fig
