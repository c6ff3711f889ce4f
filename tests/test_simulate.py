"""``python -m migration.simulate`` through its real entry point."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from tests.conftest import run_in_process

REQUIRED = (
    "nusselt_hot",
    "nusselt_cold",
    "nusselt_volume",
    "reynolds",
    "average_window",
    "lattice",
)


TINY = ["flow.ra=1e4", "flow.resolution=16", "flow.aspect_ratio=1", "flow.mach=0.2"]


def simulate(tmp_path: Path, *overrides: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return run_in_process(
        "migration.simulate", f"hydra.run.dir={tmp_path}", *overrides, timeout=timeout
    )


def test_simulate_writes_observables_and_snapshot(tmp_path):
    run = simulate(
        tmp_path,
        *TINY,
        "flow.duration=2",
        "flow.average_from=1",
        "flow.compile=false",
        "flow.write_every=0.5",
    )
    assert run.returncode == 0, run.stderr
    observables = json.loads((tmp_path / "observables.json").read_text())
    assert all(key in observables for key in REQUIRED)
    assert observables["finished"] is True
    assert observables["average_window"][0] >= 1.0
    assert observables["lattice"]["shape"] == [16, 16]
    assert (tmp_path / "snapshot.png").stat().st_size > 1000
    assert (tmp_path / "fields.pt").exists()


def test_simulate_refuses_a_bad_value_naming_the_field(tmp_path):
    # a tiny case, so that a missing check fails in seconds instead of running Ra = 1e8
    run = simulate(
        tmp_path, *TINY, "flow.compile=false", "flow.duration=1", "flow.ra=-1", timeout=60
    )
    assert run.returncode != 0
    assert "flow.ra=-1" in run.stderr
    assert "Traceback" not in run.stderr


def test_an_interrupted_run_leaves_its_results_so_far(tmp_path):
    """A run stopped by the guard mid-way still has the interim files it wrote."""
    unstable = ["flow.ra=1e9", "flow.resolution=16", "flow.aspect_ratio=1", "flow.mach=0.3"]
    run = simulate(
        tmp_path,
        *unstable,
        "flow.allow_coarse=true",
        "flow.compile=false",
        "flow.duration=20",
        "flow.average_from=0",
        "flow.write_every=4",  # a few interim writes before it diverges (at t ~ 17)
        "flow.check_every=10",
    )
    assert run.returncode == 1, run.stderr  # diverged
    observables = json.loads((tmp_path / "observables.json").read_text())
    assert observables["finished"] is False
    assert 0 < observables["average_window"][1] < 20
    rows = (tmp_path / "timeseries.csv").read_text().splitlines()
    assert len(rows) >= 3 and rows[0].startswith("time,")
    assert not list(tmp_path.glob(".*.tmp"))  # no half-written file left behind


def test_a_refused_simulation_leaves_no_folder(tmp_path):
    out = tmp_path / "run"
    run = simulate(out, *TINY, "flow.compile=false", "flow.duration=inf", timeout=60)
    assert run.returncode == 2
    assert run.stderr.strip().splitlines()[-1] == (
        "error: flow.duration=inf is not allowed: a finite number"
    )
    assert not out.exists()


def test_a_run_that_diverges_between_guard_checks_is_stopped_before_writing(tmp_path):
    """check_every beyond the run's steps: before, no check ever ran and the NaN reached the
    time averages (a traceback); now each advance ends with a check."""
    out = tmp_path / "run"
    run = simulate(
        out,
        "flow.ra=1e9",
        "flow.resolution=16",
        "flow.aspect_ratio=1",
        "flow.mach=0.3",
        "flow.allow_coarse=true",
        "flow.compile=false",
        "flow.duration=20",
        "flow.average_from=0",
        "flow.write_every=100",  # no interim write: the end is the first
        "flow.check_every=1000000",
    )
    assert run.returncode == 1
    assert "Traceback" not in run.stderr
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("error: the lattice Boltzmann run diverged at step ")
    assert not (out / "observables.json").exists()


def test_a_state_that_is_not_finite_is_caught_at_the_first_step():
    import math

    import pytest

    from migration.flows.lbm import RayleighBenardConfig, RayleighBenardSolver, SimulationDiverged

    cfg = RayleighBenardConfig(
        ra=1e4, resolution=16, aspect_ratio=1, mach=0.2, compile=False, check_every=1000
    )
    for populations in ("f_post", "g_post"):  # the flow, then the temperature
        solver = RayleighBenardSolver(cfg)
        getattr(solver, populations)[0][5, 5] = math.nan  # a view of the cell's nodes
        with pytest.raises(SimulationDiverged, match="at step 1 "):
            solver.step(1)
    solver = RayleighBenardSolver(cfg)
    solver.step(3)
    solver.f_post[0][5, 5] = math.nan  # after the first step: the end of the call checks
    with pytest.raises(SimulationDiverged, match="at step 5 "):
        solver.step(2)


def test_a_deleted_flow_is_refused_in_one_line(tmp_path):
    out = tmp_path / "run"
    run = simulate(out, "~flow", timeout=60)
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [
        "error: flow=None is not allowed: a flow, flow=rayleigh_benard"
    ]
    assert not out.exists()
