"""An independent solver of 2D Boussinesq convection, to cross-check the lattice Boltzmann one.

``python -m migration.flows.streamfunction --ra 1e5 --resolution 64 --duration 400
--average-from 200`` prints the time-averaged Nusselt numbers, kinetic energy and mean
temperature, and the final state's central plume, as one JSON line. ``--start-from
outputs/.../fields.pt`` starts it from the final state of a ``python -m migration.simulate`` run
instead of the seed: the way to test a lattice state at a Ra whose spin-up is out of reach.

The same cell as :class:`~migration.flows.lbm.RayleighBenardConfig` (``Gamma x 1``, hot bottom
T = +0.5, cold top T = -0.5, adiabatic side walls, no slip everywhere) and the same seeded
initial temperature, solved by a method that shares no numerics with :mod:`migration.flows.lbm`:
streamfunction-vorticity on a grid with the walls on nodes, Arakawa's Jacobian for advection,
Thom's wall vorticity, a sine-transform Poisson solve and a three-stage strong-stability-
preserving Runge-Kutta step. It is explicit and second order: on a CPU, a spin-up from the
seed that resolves the wall gradients is practical up to about Ra = 1e7; at 1e8, one on a grid
too coarse for them (256 nodes across H) still follows the state and its mean temperature, and a
finer grid runs tens of free-fall times from a lattice state. Its mean fields test what the
lattice Boltzmann solver's are made of. Free-fall units throughout: lengths in H, velocities in
U = sqrt(g beta dT H), times in H / U, temperatures in dT.

    dT/dt + u . grad T = grad^2 T / sqrt(Ra Pr)
    dw/dt + u . grad w = sqrt(Pr / Ra) grad^2 w + dT/dx,   w = dv/dx - du/dy
    -grad^2 psi = w,   u = dpsi/dy,   v = -dpsi/dx
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import statistics
import sys
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm

from migration.flows.lbm.rb_schema import RayleighBenardConfig, validate
from migration.flows.rayleigh_benard import RecordedFlow

# a step's bounds, well inside the explicit stability limits of RK3 with these stencils
DIFFUSION_NUMBER = 0.2  # dt * diffusivity / h^2 (the limit is about 0.31)
COURANT_NUMBER = 0.5  # dt * max(|u| + |v|) / h (the limit is about 1.7)


class StreamfunctionSolver:
    """The cell of ``cfg`` (its ``ra``, ``pr``, ``aspect_ratio``, ``resolution`` nodes across H
    and its initial mode: ``perturbation``, ``rolls``, ``noise``, ``seed``), in float64."""

    def __init__(self, cfg: RayleighBenardConfig) -> None:
        validate(cfg)
        self.cfg = cfg
        ny, nx = cfg.shape  # grid intervals across H and L: ny + 1 by nx + 1 nodes
        self.h = 1.0 / ny  # node spacing, H
        self.viscosity = math.sqrt(cfg.pr / cfg.ra)  # nu, free-fall units
        self.diffusivity = 1.0 / math.sqrt(cfg.ra * cfg.pr)  # kappa, free-fall units
        self.diffusive_dt = DIFFUSION_NUMBER * self.h**2 / max(self.viscosity, self.diffusivity)
        self.time_ff = 0.0
        y, x = self.nodes()
        generator = torch.Generator().manual_seed(cfg.seed)
        noise = torch.rand(ny + 1, nx + 1, generator=generator, dtype=torch.float64) - 0.5
        noise[0] = noise[-1] = 0.0  # the walls keep their temperatures
        self.temp = cfg.seeded_temperature(x, y) + cfg.noise * noise  # [ny+1, nx+1]
        self.vorticity = torch.zeros_like(self.temp)  # [ny+1, nx+1]
        eig_y, eig_x = _sine_eigenvalues(ny, self.h), _sine_eigenvalues(nx, self.h)
        self._inverse_eigenvalues = 1.0 / (eig_y[:, None] + eig_x[None, :])  # [ny-1, nx-1]
        weights = torch.ones(ny + 1, nx + 1, dtype=torch.float64)  # the trapezoid rule
        weights[[0, -1]] *= 0.5
        weights[:, [0, -1]] *= 0.5
        self._cell_mean_weights = weights / weights.sum()

    def nodes(self) -> tuple[Tensor, Tensor]:
        """The nodes' ``(y, x)``, each [ny+1, nx+1], H: walls at y = 0, 1 and x = 0, Gamma."""
        ny, nx = self.cfg.shape
        y = torch.arange(ny + 1, dtype=torch.float64) * self.h
        x = torch.arange(nx + 1, dtype=torch.float64) * self.h
        return torch.meshgrid(y, x, indexing="ij")

    def start_from(self, temperature: Tensor, velocity: Tensor, time_ff: float) -> None:
        """Take up a state given on cells that tile the cell, as :mod:`migration.simulate`
        writes it: ``temperature`` [my, mx] and ``velocity`` (u, v) [2, my, mx], free-fall
        units, at time ``time_ff``. The fields are read at the nodes as a recorded snapshot is
        read (:class:`~migration.flows.rayleigh_benard.RecordedFlow`: bilinear, in float32,
        with the walls at their own values), and the vorticity is the curl of that velocity."""
        my, mx = temperature.shape
        if velocity.shape != (2, my, mx) or round(self.cfg.aspect_ratio * my) != mx:
            raise ValueError(
                f"the fields' shapes {tuple(temperature.shape)} and {tuple(velocity.shape)} do "
                f"not tile a cell of aspect ratio {self.cfg.aspect_ratio:g}"
            )
        snapshot = RecordedFlow(  # the one state twice: a recording of it, held still
            velocity.expand(2, -1, -1, -1), temperature.expand(2, -1, -1), torch.tensor([0, 1.0])
        )
        ny, nx = self.cfg.shape
        y, x = self.nodes()
        points = torch.stack((x.flatten(), y.flatten()), dim=-1)  # [N, 2], the nodes
        at_start = torch.zeros(len(points), dtype=torch.float64)
        u, v = snapshot.velocity(points, at_start).T.reshape(2, ny + 1, nx + 1)
        self.temp = snapshot.temperature(points, at_start).reshape(ny + 1, nx + 1)
        self.temp[0], self.temp[-1] = 0.5, -0.5  # the plates' values, exact (the read is float32)
        self.vorticity = torch.zeros_like(self.temp)
        dv_dx = (v[1:-1, 2:] - v[1:-1, :-2]) / (2 * self.h)
        du_dy = (u[2:, 1:-1] - u[:-2, 1:-1]) / (2 * self.h)
        self.vorticity[1:-1, 1:-1] = dv_dx - du_dy
        self.time_ff = float(time_ff)

    # ---------------------------------------------------------------------- stepping
    def advance_to(self, time_ff: float) -> None:
        """Step until the time reaches ``time_ff`` (free-fall units), in equal steps within
        :data:`DIFFUSION_NUMBER` and, at the speeds of the start, :data:`COURANT_NUMBER`."""
        span = time_ff - self.time_ff
        if span <= 0:
            return
        u, v = self.velocity()
        speed = max(float((u.abs() + v.abs()).max()), 0.1)  # |u| + |v|, U; 0.1 U from rest
        steps = math.ceil(span / min(self.diffusive_dt, COURANT_NUMBER * self.h / speed))
        for _ in range(steps):
            self._step(span / steps)
        self.time_ff = time_ff
        if not bool(torch.isfinite(self.temp).all() & torch.isfinite(self.vorticity).all()):
            raise FloatingPointError(f"the streamfunction solver diverged before t={time_ff:g}")

    def _step(self, dt: float) -> None:
        """One SSP-RK3 step (Shu & Osher 1988) of ``(w, T)``."""
        w0, t0 = self.vorticity, self.temp
        dw, dt_ = self._tendencies(w0, t0)
        w1, t1 = w0 + dt * dw, t0 + dt * dt_
        dw, dt_ = self._tendencies(w1, t1)
        w2, t2 = 0.75 * w0 + 0.25 * (w1 + dt * dw), 0.75 * t0 + 0.25 * (t1 + dt * dt_)
        dw, dt_ = self._tendencies(w2, t2)
        self.vorticity = w0 / 3 + 2 / 3 * (w2 + dt * dw)
        self.temp = t0 / 3 + 2 / 3 * (t2 + dt * dt_)

    def _tendencies(self, vorticity: Tensor, temp: Tensor) -> tuple[Tensor, Tensor]:
        """``(dw/dt, dT/dt)``, each [ny+1, nx+1] (zero on the nodes a boundary condition sets)."""
        psi = self.streamfunction(vorticity)
        h2 = self.h**2
        w = vorticity.clone()  # Thom: no slip sets the wall vorticity from psi (= 0 on walls)
        w[0], w[-1] = -2 * psi[1] / h2, -2 * psi[-2] / h2
        w[:, 0], w[:, -1] = -2 * psi[:, 1] / h2, -2 * psi[:, -2] / h2
        dw = torch.zeros_like(w)
        buoyancy = (temp[1:-1, 2:] - temp[1:-1, :-2]) / (2 * self.h)  # dT/dx
        dw[1:-1, 1:-1] = -_jacobian(w, psi, self.h) + self.viscosity * _laplacian(w, h2) + buoyancy
        # adiabatic sides: the temperature mirrored across them; no slip: dpsi/dx = 0 there
        temp_ = torch.cat([temp[:, 1:2], temp, temp[:, -2:-1]], dim=1)  # [ny+1, nx+3]
        psi_ = torch.cat([psi[:, 1:2], psi, psi[:, -2:-1]], dim=1)
        dtemp = torch.zeros_like(temp)
        dtemp[1:-1] = -_jacobian(temp_, psi_, self.h) + self.diffusivity * _laplacian(temp_, h2)
        return dw, dtemp

    # -------------------------------------------------------------------- observables
    def streamfunction(self, vorticity: Tensor | None = None) -> Tensor:
        """``psi`` [ny+1, nx+1] of ``-grad^2 psi = w``, zero on the walls."""
        w = self.vorticity if vorticity is None else vorticity
        psi = torch.zeros_like(w)
        transformed = _sine_transform(_sine_transform(w[1:-1, 1:-1], 0), 1)
        transformed *= self._inverse_eigenvalues
        psi[1:-1, 1:-1] = _sine_transform(_sine_transform(transformed, 0), 1)
        return psi

    def velocity(self) -> tuple[Tensor, Tensor]:
        """``(u, v)``, each [ny+1, nx+1], free-fall units (zero on the walls)."""
        psi = self.streamfunction()
        u, v = torch.zeros_like(psi), torch.zeros_like(psi)
        u[1:-1] = (psi[2:] - psi[:-2]) / (2 * self.h)
        v[:, 1:-1] = -(psi[:, 2:] - psi[:, :-2]) / (2 * self.h)
        return u, v

    def nusselt(self) -> dict[str, float]:
        """``{"hot", "cold"}``: ``-dT/dy`` at the walls, averaged along them (second-order
        one-sided gradients; 1 for conduction)."""
        t, h = self.temp, self.h
        along = self._cell_mean_weights[0] / self._cell_mean_weights[0].sum()  # [nx+1]
        hot = -(-3 * t[0] + 4 * t[1] - t[2]) / (2 * h)
        cold = -(3 * t[-1] - 4 * t[-2] + t[-3]) / (2 * h)
        return {"hot": float((hot * along).sum()), "cold": float((cold * along).sum())}

    def temperature_mean(self) -> float:
        """Mean temperature over the cell (0 for a state that has the cell's up-down symmetry)."""
        return float((self.temp * self._cell_mean_weights).sum())

    def kinetic_energy(self) -> float:
        """``<|u|^2> / 2`` over the cell, free-fall units."""
        u, v = self.velocity()
        return float((0.5 * (u.square() + v.square()) * self._cell_mean_weights).sum())

    def centre_vertical_velocity(self) -> float:
        """``v`` at the cell's centre, U: in a two-roll state, the central plume's way (below 0,
        a cold plume sinking between the rolls; above 0, a hot one rising)."""
        _, v = self.velocity()
        return float(v[v.shape[0] // 2, v.shape[1] // 2])


def _sine_eigenvalues(n: int, h: float) -> Tensor:
    """The eigenvalues [n-1] of the 1D three-point ``-d^2/dx^2`` with zero values at both ends,
    spacing ``h``; its eigenvectors are the sine modes of :func:`_sine_transform`."""
    k = torch.arange(1, n, dtype=torch.float64)
    return (2 - 2 * torch.cos(math.pi * k / n)) / h**2


def _sine_transform(f: Tensor, dim: int) -> Tensor:
    """The orthonormal type-I sine transform of ``f`` along ``dim`` (its own inverse):
    ``sqrt(2/n) sum_j f_j sin(pi j k / n)`` for ``j, k = 1 .. n-1``, with ``n - 1`` the length
    along ``dim``. By a real FFT of the odd extension ``[0, f, 0, -reversed f]``, whose
    imaginary part is ``-2`` times the sum: ``O(n log n)`` where a matrix product is ``O(n^2)``."""
    n = f.shape[dim] + 1
    zero = torch.zeros_like(f.narrow(dim, 0, 1))
    odd = torch.cat([zero, f, zero, -f.flip(dim)], dim)  # length 2n along dim
    return torch.fft.rfft(odd, dim=dim).imag.narrow(dim, 1, n - 1) * -math.sqrt(0.5 / n)


def _jacobian(a: Tensor, b: Tensor, h: float) -> Tensor:
    """Arakawa's (1966) energy- and enstrophy-conserving ``da/dx db/dy - da/dy db/dx`` at the
    interior nodes [ny-1, nx-1] of ``a``, ``b`` [ny+1, nx+1]; ``u . grad q = J(q, psi)``."""

    def around(f: Tensor) -> tuple[Tensor, ...]:  # E, W, N, S, NE, SE, NW, SW neighbours
        return (f[1:-1, 2:], f[1:-1, :-2], f[2:, 1:-1], f[:-2, 1:-1],
                f[2:, 2:], f[:-2, 2:], f[2:, :-2], f[:-2, :-2])  # fmt: skip

    a_e, a_w, a_n, a_s, a_ne, a_se, a_nw, a_sw = around(a)
    b_e, b_w, b_n, b_s, b_ne, b_se, b_nw, b_sw = around(b)
    plus_plus = (a_e - a_w) * (b_n - b_s) - (a_n - a_s) * (b_e - b_w)
    plus_cross = (
        a_e * (b_ne - b_se) - a_w * (b_nw - b_sw) - a_n * (b_ne - b_nw) + a_s * (b_se - b_sw)
    )
    cross_plus = (
        b_n * (a_ne - a_nw) - b_s * (a_se - a_sw) - b_e * (a_ne - a_se) + b_w * (a_nw - a_sw)
    )
    return (plus_plus + plus_cross + cross_plus) / (12 * h * h)


def _laplacian(f: Tensor, h2: float) -> Tensor:
    """The five-point Laplacian at the interior nodes of ``f``; ``h2`` the spacing squared."""
    return (f[1:-1, 2:] + f[1:-1, :-2] + f[2:, 1:-1] + f[:-2, 1:-1] - 4 * f[1:-1, 1:-1]) / h2


def time_averages(
    solver: StreamfunctionSolver,
    duration: float,
    average_from: float,
    sample_every: float,
    progress: bool = False,
) -> dict[str, float]:
    """Run ``solver`` for ``duration`` free-fall times from its present time and average its
    observables over the part of that run from ``average_from`` on, sampled every
    ``sample_every`` free-fall times (a progress bar if asked)."""
    samples = []
    start = solver.time_ff
    count = math.floor(duration / sample_every + 1e-9)
    bar = tqdm(range(1, count + 1), desc="streamfunction", unit="sample", disable=not progress)
    for index in bar:
        solver.advance_to(start + index * sample_every)
        if index * sample_every >= average_from:
            nu = solver.nusselt()
            samples.append(
                {
                    "nusselt_hot": nu["hot"],
                    "nusselt_cold": nu["cold"],
                    "kinetic_energy": solver.kinetic_energy(),
                    "temperature_mean": solver.temperature_mean(),
                }
            )
    return {name: statistics.fmean(s[name] for s in samples) for name in samples[0]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m migration.flows.streamfunction",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--ra", type=float, default=1e5, help="Rayleigh number")
    parser.add_argument("--pr", type=float, default=0.71, help="Prandtl number")
    parser.add_argument("--aspect-ratio", type=float, default=2.0, help="width / height, Gamma")
    parser.add_argument("--resolution", type=int, default=64, help="nodes across H")
    parser.add_argument("--rolls", type=int, default=0, help="rolls seeded; 0: round(Gamma)")
    parser.add_argument(
        "--start-from",
        type=Path,
        help="a fields.pt of `python -m migration.simulate` to start from instead of the seed",
    )
    parser.add_argument("--duration", type=float, default=400.0, help="free-fall times run")
    parser.add_argument(
        "--average-from",
        type=float,
        default=200.0,
        help="average from this many free-fall times into the run",
    )
    args = parser.parse_args(argv)
    if not 0 <= args.average_from < args.duration:
        parser.error(f"--average-from must lie in [0, --duration={args.duration:g})")
    cfg = RayleighBenardConfig(
        ra=args.ra,
        pr=args.pr,
        aspect_ratio=args.aspect_ratio,
        resolution=args.resolution,
        rolls=args.rolls,
        allow_coarse=True,
    )
    try:
        solver = StreamfunctionSolver(cfg)
        if args.start_from is not None:
            solver.start_from(**_simulated_fields(args.start_from, cfg))
    except ValueError as error:  # ConfigError: a field out of range, named; or unfit fields
        parser.error(str(error))
    start = {"time_ff": solver.time_ff, "temperature_mean": solver.temperature_mean()}
    averages = time_averages(
        solver, args.duration, args.average_from, sample_every=0.1, progress=sys.stderr.isatty()
    )
    final = {
        "time_ff": solver.time_ff,
        "temperature_mean": solver.temperature_mean(),
        "centre_vertical_velocity": solver.centre_vertical_velocity(),
    }
    config = {**vars(args), "start_from": args.start_from and str(args.start_from)}
    print(json.dumps({"config": config, "averages": averages, "start": start, "final": final}))


def _simulated_fields(path: Path, cfg: RayleighBenardConfig) -> dict:
    """The ``temperature``, ``velocity`` and ``time_ff`` of ``path``, a ``fields.pt`` of
    :mod:`migration.simulate`, loaded as tensors only; the ``observables.json`` beside it, if
    there is one, must name the same ``ra``, ``pr`` and ``aspect_ratio`` as ``cfg``."""
    try:
        fields = torch.load(path, map_location="cpu", weights_only=True)
        state = {
            "temperature": fields["temperature"],
            "velocity": fields["velocity"],
            "time_ff": float(fields["time"]),
        }
    except (OSError, RuntimeError, KeyError, TypeError, pickle.UnpicklingError) as error:
        reason = (str(error).splitlines() or [type(error).__name__])[0]
        raise ValueError(
            f"--start-from {path}: not a fields.pt of migration.simulate ({reason})"
        ) from None
    observables = path.with_name("observables.json")
    if observables.is_file():
        try:
            written = json.loads(observables.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{observables}: not JSON ({error})") from None
        for name in ("ra", "pr", "aspect_ratio"):
            value = written.get(name) if isinstance(written, dict) else None
            if not isinstance(value, (int, float)) or not math.isclose(
                value, getattr(cfg, name), rel_tol=1e-9
            ):
                raise ValueError(
                    f"--start-from {path}: its {name}={value} is not the "
                    f"--{name.replace('_', '-')}={getattr(cfg, name):g} asked for"
                )
    return state


if __name__ == "__main__":
    main()
