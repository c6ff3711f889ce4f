"""Animation of a trained policy: ``python -m migration.animate <run dir>``.

The smart agent (the policy training ended on, or ``--checkpoint``) and its naive twin move
together through the evolving flow, drawn beneath them (velocity vectors coloured by speed; the
temperature too in a flow that has one) and, in grey, the forward FTLE field of the flow at each
frame over the episode's duration (its repelling Lagrangian coherent structures:
:mod:`migration.flows.lyapunov`; ``--no-ftle`` leaves it out), each with its trail and
cumulative E_propel. Written
as ``animation.gif`` (matplotlib's PillowWriter) into the checkpoint's evaluation folder
(``eval/``, ``eval-<name>/``), and as ``animation.mp4`` too where ffmpeg is installed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402
from tqdm import tqdm  # noqa: E402

from migration import build, plots  # noqa: E402
from migration.atomic import write_atomic  # noqa: E402
from migration.flows.lyapunov import ftle_field  # noqa: E402
from migration.metrics import Evaluation  # noqa: E402
from migration.persistence import stored_config  # noqa: E402
from migration.rollouts import evaluate_actor  # noqa: E402
from migration.run_folder import CHECKPOINTS, RunFolder, RunFolderBusy  # noqa: E402
from migration.splits import TEST  # noqa: E402

DPI = 80  # 960 x 340 pixels a frame


def frame_steps(steps: int, max_frames: int) -> np.ndarray:
    """The step indices drawn, from 0 to ``steps`` (the last always), at most ``max_frames``."""
    return np.unique(np.linspace(0, steps, min(max_frames, steps + 1)).round().astype(int))


def make_animation(
    evaluation: Evaluation,
    episode: int,
    dt: float,
    max_frames: int,
    temperature: bool,
    ftle: bool = False,
) -> tuple[plt.Figure, animation.FuncAnimation]:
    """The smart agent of ``episode`` and its naive twin through the flow, one frame per drawn
    step (:func:`frame_steps`) of ``dt``; the flow at the episode's flow time
    ``release_time + t``; with ``ftle``, the forward FTLE field of every frame beneath (one
    batch of particles for all frames). Returns the figure and its animation."""
    flow = evaluation.flow
    smart, naive = evaluation.smart[episode], evaluation.naive[episode]
    steps = max(len(smart["time"]), len(naive["time"])) - 1
    frames = frame_steps(steps, max_frames)
    release = smart.get("release_time", 0.0)
    fig, (ax, energy_ax) = plt.subplots(
        1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [2.2, 1]}, constrained_layout=True
    )
    X, Y, U, V = plots.flow_grid(flow, release, nx=28)
    extent = (0, flow.length, 0, flow.height)
    lyapunov = None
    if ftle:  # [F, ny, nx], over the episode's duration from each frame's flow time
        horizon = float(smart["time"][-1])
        lyapunov = ftle_field(flow, (release + frames * dt).tolist(), horizon, nx=97).forward
        ridges = ax.imshow(lyapunov[0].numpy(), origin="lower", extent=extent, cmap="Greys")
        ridges.set_clim(0, float(lyapunov.nan_to_num(0).max()) or 1.0)
    if temperature:
        *_, T = plots.temperature_grid(flow, release, nx=96)
        image = ax.imshow(T, origin="lower", extent=extent, cmap="coolwarm", vmin=-0.5, vmax=0.5)
        image.set_alpha(0.6 if ftle else 1.0)
        quiver = ax.quiver(X, Y, U, V, color="k", alpha=0.6, scale=12 * flow.max_speed)
    else:
        image = None
        quiver = plots.draw_flow_vectors(ax, flow, release, flow.max_speed)
    plots.draw_domain(ax, flow, smart["start"].tolist(), smart["goal"].tolist())
    smart_pos, naive_pos = smart["position"].numpy(), naive["position"].numpy()
    (naive_trail,) = ax.plot([], [], "--", color="tab:gray", lw=1.5, label="naive")
    (smart_trail,) = ax.plot([], [], "-", color="k", lw=2, label="smart")
    (naive_dot,) = ax.plot([], [], "o", color="tab:gray", ms=7)
    (smart_dot,) = ax.plot([], [], "o", color="k", ms=7)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    for traj, color in ((naive, "tab:gray"), (smart, "k")):  # the whole curves, faint
        energy_ax.plot(traj["time"], traj["E_propel"], color=color, lw=1, alpha=0.3)
    (naive_energy,) = energy_ax.plot([], [], color="tab:gray", lw=2, label="naive")
    (smart_energy,) = energy_ax.plot([], [], color="k", lw=2, label="smart")
    energy_ax.set_xlabel("t")
    energy_ax.set_ylabel("E_propel")
    energy_ax.legend(loc="upper left")
    fig.canvas.draw()  # lay the figure out once, not at every frame
    fig.set_layout_engine("none")

    def draw(k: int):
        t = k * dt
        if lyapunov is not None:
            ridges.set_data(lyapunov[int(np.searchsorted(frames, k))].numpy())
        _, _, U, V = plots.flow_grid(flow, release + t, nx=28)
        if image is None:
            quiver.set_UVC(U, V, np.hypot(U, V))
        else:
            quiver.set_UVC(U, V)
            image.set_data(plots.temperature_grid(flow, release + t, nx=96)[2])
        for pos, trail, dot, traj, line in (
            (smart_pos, smart_trail, smart_dot, smart, smart_energy),
            (naive_pos, naive_trail, naive_dot, naive, naive_energy),
        ):
            j = min(k, len(pos) - 1)  # an agent that has arrived stays at its last point
            trail.set_data(pos[: j + 1, 0], pos[: j + 1, 1])
            dot.set_data(pos[j : j + 1, 0], pos[j : j + 1, 1])
            line.set_data(traj["time"][: j + 1].numpy(), traj["E_propel"][: j + 1].numpy())
        ax.set_title(f"t = {t:.1f}  ({smart['outcome']} at t = {float(smart['time'][-1]):.1f})")
        return []

    return fig, animation.FuncAnimation(fig, draw, frames=frames, blit=False)


def save_animation(anim: animation.FuncAnimation, path: Path, writer, frames: int) -> Path:
    """Render ``anim`` with ``writer`` into a temporary file, then move it onto ``path``
    atomically (:func:`migration.atomic.write_atomic`), with a progress bar over the frames."""
    with tempfile.TemporaryDirectory() as tmp, tqdm(total=frames, desc=path.name) as bar:
        scratch = Path(tmp) / path.name
        anim.save(scratch, writer=writer, dpi=DPI, progress_callback=lambda i, n: bar.update(1))
        data = scratch.read_bytes()
    return write_atomic(path, lambda file: file.write(data))


def animate_run(
    run_dir: str | Path,
    checkpoint: str | None = None,
    episode: int | None = None,
    fps: int = 15,
    max_frames: int = 200,
    ftle: bool = True,
) -> list[Path]:
    """Animate a run's policy (default: the policy training ended on) in its evaluation
    episode ``episode`` (default: the best return), over the flow's FTLE field unless not
    ``ftle``; return the files written."""
    if fps < 1 or max_frames < 2:
        raise ValueError(f"fps={fps} and max_frames={max_frames}: fps >= 1, max_frames >= 2")
    run = RunFolder(run_dir)
    cfg = stored_config(run)
    final = run.final_checkpoint(cfg.train.stop_when_solved)
    checkpoint = checkpoint or final
    env = build.make_test_envs(cfg)[TEST]
    count = env.num_agents
    if episode is not None and not 0 <= episode < count:
        raise ValueError(f"--episode={episode} is not allowed: 0..{count - 1} (the test set)")
    evaluation = evaluate_actor(env, build.load_policy(cfg, env, run.checkpoint(checkpoint)))
    episode = evaluation.best if episode is None else episode
    fig, anim = make_animation(
        evaluation, episode, cfg.env.dt, max_frames, cfg.flow.has_temperature, ftle
    )
    frames = len(frame_steps(len(evaluation.smart[episode]["time"]) - 1, max_frames))
    out = run.eval_dir(checkpoint, final)
    with run.writer_lock():
        written = [save_animation(anim, out / "animation.gif", animation.PillowWriter(fps), frames)]
        if animation.writers.is_available("ffmpeg"):
            mp4 = animation.FFMpegWriter(fps=fps)
            written.append(save_animation(anim, out / "animation.mp4", mp4, frames))
    plt.close(fig)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.animate", description=__doc__)
    parser.add_argument("run_dir", help="a training run folder (holds .hydra/ and checkpoints/)")
    parser.add_argument(
        "--checkpoint", choices=CHECKPOINTS, help="default: the policy training ended on"
    )
    parser.add_argument(
        "--episode", type=int, help="which evaluation episode (default: the best return)"
    )
    parser.add_argument("--fps", type=int, default=15, help="frames per second (default 15)")
    parser.add_argument(
        "--max-frames", type=int, default=200, help="at most this many frames (default 200)"
    )
    parser.add_argument(
        "--no-ftle", action="store_true", help="leave out the FTLE field beneath the agents"
    )
    args = parser.parse_args(argv)
    try:
        written = animate_run(
            args.run_dir, args.checkpoint, args.episode, args.fps, args.max_frames, not args.no_ftle
        )
    except (FileNotFoundError, ValueError, RunFolderBusy) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    for path in written:
        print(path)


if __name__ == "__main__":
    main()
