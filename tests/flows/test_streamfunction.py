"""The streamfunction-vorticity solver, and what it says of the lattice Boltzmann solver."""

from __future__ import annotations

import json
import math

import pytest
import torch

from migration.flows.lbm import RayleighBenardConfig, RayleighBenardSolver
from migration.flows.streamfunction import (
    StreamfunctionSolver,
    _laplacian,
    _sine_transform,
    main,
)


def test_the_sine_transform_is_the_orthonormal_sum_and_its_own_inverse():
    values = torch.rand(6, 9, generator=torch.Generator().manual_seed(0)).double()
    j = torch.arange(1, 10, dtype=torch.float64)  # n = 10 along dim 1
    sines = torch.sin(math.pi * j[:, None] * j[None, :] / 10) * math.sqrt(2 / 10)
    torch.testing.assert_close(_sine_transform(values, 1), values @ sines)
    torch.testing.assert_close(_sine_transform(_sine_transform(values, 0), 0), values)


def test_the_poisson_solve_inverts_the_five_point_laplacian():
    solver = StreamfunctionSolver(RayleighBenardConfig(ra=1e4, resolution=12, allow_coarse=True))
    vorticity = torch.rand(solver.temp.shape, generator=torch.Generator().manual_seed(0)).double()
    psi = solver.streamfunction(vorticity)
    assert psi[[0, -1]].abs().max() == 0 and psi[:, [0, -1]].abs().max() == 0  # walls
    torch.testing.assert_close(-_laplacian(psi, solver.h**2), vorticity[1:-1, 1:-1])


def test_below_onset_the_cell_stays_conductive():
    solver = StreamfunctionSolver(
        RayleighBenardConfig(ra=1e3, resolution=16, perturbation=0.05, allow_coarse=True)
    )
    solver.advance_to(25.0)  # perturbations decay at Ra = 1000 < 1708
    assert solver.kinetic_energy() < 1e-8
    nu = solver.nusselt()
    assert nu["hot"] == pytest.approx(1.0, abs=2e-3) and nu["cold"] == pytest.approx(1.0, abs=2e-3)
    assert abs(solver.temperature_mean()) < 1e-4


def test_both_solvers_find_the_same_warm_bulk_in_the_steady_two_roll_state():
    """Ra = 3e4, Gamma = 2: the two rolls seeded by the same mode settle, in both solvers, with the
    cold plume sinking between them and a bulk warmer than the mean of the walls. No symmetry of
    the cell asks a two-roll state for a zero mean temperature, and two methods that share no
    numerics agree on its value."""
    cfg = RayleighBenardConfig(
        ra=3e4, resolution=24, mach=0.2, compile=False, allow_coarse=True, noise=0.0
    )
    lattice, reference = RayleighBenardSolver(cfg), StreamfunctionSolver(cfg)
    for solver in (lattice, reference):
        solver.advance_to(60.0)  # steady within 0.001 in the mean temperature from t ~ 50
    lattice_column = lattice.temperature().double()[:, cfg.resolution]  # nodes either side of
    lattice_column += lattice.temperature().double()[:, cfg.resolution - 1]  # the middle
    assert float(lattice_column.mean()) < -0.1  # the sinking cold plume
    assert float(reference.temp[:, cfg.resolution].mean()) < -0.05
    assert reference.centre_vertical_velocity() < -0.1
    assert reference.temperature_mean() > 0.03
    assert lattice.temperature_mean() == pytest.approx(reference.temperature_mean(), abs=0.003)
    assert lattice.kinetic_energy() == pytest.approx(reference.kinetic_energy(), rel=0.03)


@pytest.mark.parametrize(
    "argv, named",
    [
        (["--resolution", "0"], "resolution"),
        (["--ra", "-1"], "ra"),
        (["--duration", "10", "--average-from", "20"], "--average-from"),
        (["--start-from", "no-such-fields.pt"], "--start-from no-such-fields.pt"),
    ],
)
def test_a_bad_argument_is_refused_in_one_line_before_any_work(argv, named, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert named in error


def test_the_command_prints_its_averages_as_one_json_line(capsys):
    main(["--ra", "1e3", "--resolution", "8", "--duration", "0.5", "--average-from", "0.2"])
    (line,) = capsys.readouterr().out.strip().splitlines()
    printed = json.loads(line)
    assert printed["config"]["ra"] == 1e3
    assert set(printed["averages"]) == {
        "nusselt_hot",
        "nusselt_cold",
        "kinetic_energy",
        "temperature_mean",
    }
    assert printed["averages"]["nusselt_hot"] == pytest.approx(1.0, abs=0.05)  # conductive
    assert printed["final"]["time_ff"] == pytest.approx(0.5)
    assert abs(printed["final"]["centre_vertical_velocity"]) < 0.05


def _cell_fields(cfg: RayleighBenardConfig, amplitude: float = 0.01) -> dict:
    """Conduction, ``T = 1/2 - y``, stirred by one roll ``psi = a sin^2(pi x / Gamma) sin^2(pi
    y)``, at the centres of ``cfg.resolution`` cells across H, as migration.simulate writes
    them; and ``psi`` itself."""
    ny, nx = cfg.shape
    y = (torch.arange(ny, dtype=torch.float64) + 0.5) / ny
    x = (torch.arange(nx, dtype=torch.float64) + 0.5) / ny
    y, x = torch.meshgrid(y, x, indexing="ij")
    k = math.pi / cfg.aspect_ratio
    u = amplitude * torch.sin(k * x) ** 2 * math.pi * torch.sin(2 * math.pi * y)  # dpsi/dy
    v = -amplitude * k * torch.sin(2 * k * x) * torch.sin(math.pi * y) ** 2  # -dpsi/dx
    return {"temperature": 0.5 - y, "velocity": torch.stack((u, v))}


def test_a_state_on_cells_is_taken_up_on_the_nodes_walls_included():
    cfg = RayleighBenardConfig(ra=1e4, resolution=32, allow_coarse=True)
    solver = StreamfunctionSolver(cfg)
    solver.start_from(**_cell_fields(cfg), time_ff=12.5)
    assert solver.time_ff == 12.5
    y = torch.arange(cfg.resolution + 1, dtype=torch.float64) / cfg.resolution
    torch.testing.assert_close(solver.temp, (0.5 - y)[:, None].expand_as(solver.temp))
    x = torch.arange(2 * cfg.resolution + 1, dtype=torch.float64) / cfg.resolution
    y, x = torch.meshgrid(y, x, indexing="ij")
    psi = 0.01 * torch.sin(math.pi * x / 2) ** 2 * torch.sin(math.pi * y) ** 2
    error = (solver.streamfunction() - psi).abs().max()  # the curl, then the Poisson solve
    assert error < 0.02 * psi.max()  # second order: 2.9%, 0.73%, 0.18% at 16, 32, 64 cells


def test_the_command_starts_from_a_simulated_fields_file(tmp_path, capsys):
    cfg = RayleighBenardConfig(ra=1e3, resolution=8, allow_coarse=True)
    torch.save(_cell_fields(cfg) | {"time": 12.5}, tmp_path / "fields.pt")
    (tmp_path / "observables.json").write_text(
        json.dumps({"ra": 1e3, "pr": 0.71, "aspect_ratio": 2.0})
    )
    argv = ["--ra", "1e3", "--resolution", "8", "--start-from", str(tmp_path / "fields.pt")]
    main([*argv, "--duration", "0.5", "--average-from", "0.2"])
    printed = json.loads(capsys.readouterr().out)
    assert printed["start"]["time_ff"] == 12.5
    assert printed["final"]["time_ff"] == pytest.approx(13.0)
    assert printed["start"]["temperature_mean"] == pytest.approx(0.0, abs=1e-6)  # float32 read
    with pytest.raises(SystemExit):  # the file's Ra is not the one asked for
        main(["--ra", "1e4", *argv[2:]])
    assert "its ra=1000.0 is not the --ra=10000" in capsys.readouterr().err
    for foreign in ("[]", '{"ra": "1e3", "pr": 0.71, "aspect_ratio": 2.0}'):
        (tmp_path / "observables.json").write_text(foreign)  # valid JSON, not the metadata
        with pytest.raises(SystemExit):
            main(argv)
        assert "its ra=" in capsys.readouterr().err
    (tmp_path / "observables.json").write_text("{")  # cut short
    with pytest.raises(SystemExit):
        main(argv)
    assert "observables.json: not JSON" in capsys.readouterr().err
