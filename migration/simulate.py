"""``python -m migration.simulate flow=rayleigh_benard flow.ra=1e6 flow.duration=100``.

Runs the Rayleigh-Benard lattice Boltzmann solver alone and writes, into the Hydra run
folder: ``observables.json`` (time-averaged Nusselt numbers three ways and Reynolds
number, the averaging window, the lattice parameters), ``timeseries.csv`` (the sampled
observables), ``fields.pt`` (final velocity and temperature, free-fall units) and
``snapshot.png`` (temperature contour with velocity vectors).

The same four files are also written every ``flow.write_every`` free-fall times during the
run (atomically: a reader never sees a half-written file), with ``"finished": false`` in
``observables.json``, so an interrupted run leaves its results so far.
"""

from __future__ import annotations

import csv
import io
import math
import statistics
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from migration.atomic import save_torch_atomic, savefig_atomic, write_json_atomic, write_text_atomic
from migration.cases import register_flows
from migration.checks import require
from migration.flows.lbm import (
    ConfigError,
    RayleighBenardConfig,
    RayleighBenardSolver,
    SimulationDiverged,
    validate,
)
from migration.flows.lbm.guards import check_resolution
from migration.flows.lbm.observables import snapshot_figure
from migration.hydra_start import undo_start

AVERAGED = (
    "nusselt_hot",
    "nusselt_cold",
    "nusselt_volume",
    "nusselt_hot_flux",
    "nusselt_cold_flux",
    "reynolds",
    "kinetic_energy",
    "temperature_mean",
)

register_flows()  # flow=rayleigh_benard, the recorded flow's schema (migration.cases)


def run(cfg: RayleighBenardConfig, out_dir: Path) -> dict:
    """Run ``cfg`` to ``cfg.duration`` and write the results into ``out_dir``."""
    solver = RayleighBenardSolver(cfg)
    mass_start = solver.mass_lu()
    samples: list[dict[str, float]] = []
    next_write = cfg.write_every
    with tqdm(_sample_times(cfg), desc="Rayleigh-Benard", unit="sample", mininterval=1.0) as bar:
        for time_ff in bar:
            solver.advance_to(time_ff)
            sample = solver.observables()
            samples.append(sample)
            bar.set_postfix_str(f"t={sample['time']:.1f} Nu={sample['nusselt_hot']:.3f}")
            if sample["time"] >= next_write and time_ff < cfg.duration:
                write_results(out_dir, cfg, solver, samples, mass_start, finished=False)
                next_write += cfg.write_every
    return write_results(out_dir, cfg, solver, samples, mass_start, finished=True)


def write_results(
    out_dir: Path,
    cfg: RayleighBenardConfig,
    solver: RayleighBenardSolver,
    samples: list[dict[str, float]],
    mass_start: float,
    finished: bool,
) -> dict:
    """Write ``observables.json``, ``timeseries.csv``, ``fields.pt`` and ``snapshot.png``;
    a state that is not finite (:meth:`RayleighBenardSolver.check`) or a sample that is not
    stops the run instead, with :class:`SimulationDiverged`."""
    solver.check()
    for sample in samples:
        if not all(math.isfinite(value) for value in sample.values()):
            raise SimulationDiverged(
                f"an observable is not finite at t = {sample['time']:.2f} free-fall times: "
                f"{sample}; increase flow.resolution or lower flow.mach"
            )
    summary = summarise(cfg, solver, samples, mass_start)
    summary["finished"] = finished
    write_json_atomic(out_dir / "observables.json", summary)
    write_text_atomic(out_dir / "timeseries.csv", _csv(samples))
    save_torch_atomic(
        out_dir / "fields.pt",
        {
            "time": solver.time_ff,
            "velocity": solver.velocity_ff().cpu(),
            "temperature": solver.temperature().cpu(),
        },
    )
    _save_snapshot(out_dir / "snapshot.png", cfg, solver)
    return summary


def _save_snapshot(path: Path, cfg: RayleighBenardConfig, solver: RayleighBenardSolver) -> None:
    title = f"Ra={cfg.ra:g} Pr={cfg.pr:g}"
    figure = snapshot_figure(solver.temperature(), solver.velocity_ff(), solver.time_ff, title)
    savefig_atomic(path, figure, dpi=120)
    import matplotlib.pyplot as plt  # after snapshot_figure has chosen the Agg backend

    plt.close(figure)


def _sample_times(cfg: RayleighBenardConfig) -> list[float]:
    count = max(1, round(cfg.duration / cfg.sample_every))
    return [cfg.duration * (k + 1) / count for k in range(count)]


def summarise(cfg: RayleighBenardConfig, solver, samples: list[dict], mass_start: float) -> dict:
    """Time averages over ``[average_from, duration]`` with the lattice parameters."""
    window = [s for s in samples if s["time"] >= cfg.average_from] or samples[-1:]
    summary: dict = {name: statistics.fmean(s[name] for s in window) for name in AVERAGED}
    summary.update({f"{name}_std": statistics.pstdev(s[name] for s in window) for name in AVERAGED})
    summary["average_window"] = [window[0]["time"], window[-1]["time"]]
    summary["samples"] = len(window)
    summary["ra"], summary["pr"], summary["aspect_ratio"] = cfg.ra, cfg.pr, cfg.aspect_ratio
    summary["lattice"] = {
        **solver.units.as_dict(),
        "shape": list(solver.shape),
        "steps": solver.steps,
        "dtype": cfg.dtype,
        "relaxation_rates": vars(solver.parameters),
    }
    summary["mass_relative_drift"] = (solver.mass_lu() - mass_start) / mass_start
    return summary


def _csv(samples: list[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(samples[0]))
    writer.writeheader()
    writer.writerows(samples)
    return buffer.getvalue()


@hydra.main(version_base=None, config_path="../conf", config_name="simulate")
def main(config: DictConfig) -> None:
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        flow = None if OmegaConf.is_missing(config, "flow") else config.get("flow")
        require(isinstance(flow, DictConfig), "flow", flow, "a flow, flow=rayleigh_benard")
        cfg: RayleighBenardConfig = OmegaConf.to_object(flow)
        validate(cfg)  # before any work: a refused run leaves no folder
        check_resolution(cfg)
    except ConfigError as error:
        undo_start(out_dir)  # refused before any work: what this start made, and only that
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    try:
        summary = run(cfg, out_dir)
    except (ConfigError, SimulationDiverged) as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2 if isinstance(error, ConfigError) else 1)
    print(
        "Nu (hot, cold, volume) = "
        f"{summary['nusselt_hot']:.4f}, {summary['nusselt_cold']:.4f}, "
        f"{summary['nusselt_volume']:.4f}; Re = {summary['reynolds']:.1f} "
        f"over t = {summary['average_window'][0]:.1f}..{summary['average_window'][1]:.1f}"
    )
    print(f"results in {out_dir}")


if __name__ == "__main__":
    main()
