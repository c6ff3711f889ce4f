"""``python -m migration.bench lbm [--json FILE] [--threads N]``: MLUPS against the bandwidth bound.

Measures, in one run: the memory-copy bandwidth of this machine (read + write) on a buffer
the size of the lattice state, the bandwidth bound it implies for a D2Q9 + D2Q5 step (every
population read once and written once: ``(9 + 5) * 2 * itemsize`` bytes per node update),
and the million lattice-node updates per second of the compiled and the eager step.
"""

from __future__ import annotations

import argparse
import time

import torch

from migration.bench.records import Record, report
from migration.flows.lbm.solver import DTYPES
from migration.flows.lbm.stencils import POPULATIONS_PER_NODE
from migration.flows.lbm.step import StepParameters, compiled_step, lbm_step
from migration.flows.lbm.units import LatticeUnits


def copy_bandwidth(nbytes: int, repeats: int, device: torch.device) -> float:
    """Bytes per second of ``dst.copy_(src)``, counting the read and the write."""
    src = torch.rand(nbytes // 4, device=device)
    dst = torch.empty_like(src)
    best = float("inf")
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        dst.copy_(src)
        _sync(device)
        best = min(best, time.perf_counter() - start)
    return 2 * src.numel() * 4 / best


def step_mlups(step, shape, dtype, device, steps: int) -> float:
    """Million node updates per second of ``step`` on an ``[ny, nx]`` Ra = 1e8 state."""
    ny, nx = shape
    units = LatticeUnits(ra=1e8, pr=0.71, resolution=ny, mach=0.1)
    params = StepParameters.from_units(units).as_tensor(dtype, device)
    generator = torch.Generator().manual_seed(0)
    f = [1e-3 * torch.randn(ny, nx, generator=generator, dtype=dtype).to(device) for _ in range(9)]
    g = [0.1 * torch.randn(ny, nx, generator=generator, dtype=dtype).to(device) for _ in range(5)]
    for _ in range(3):  # compile and warm up
        f, g = step(f, g, params)
    _sync(device)
    start = time.perf_counter()
    for _ in range(steps):
        f, g = step(f, g, params)
    _sync(device)
    return ny * nx * steps / (time.perf_counter() - start) / 1e6


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench lbm", description=__doc__)
    parser.add_argument("--json", help="write the records to this file")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    parser.add_argument("--nx", type=int, default=512)
    parser.add_argument("--ny", type=int, default=256)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="float32")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-eager", action="store_true", help="skip the eager step")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device, dtype = torch.device(args.device), DTYPES[args.dtype]
    shape = (args.ny, args.nx)
    itemsize = torch.empty((), dtype=dtype).element_size()
    bytes_per_node = POPULATIONS_PER_NODE * 2 * itemsize
    state_bytes = POPULATIONS_PER_NODE * args.ny * args.nx * itemsize
    bandwidth = copy_bandwidth(state_bytes, repeats=50, device=device)
    dram_bandwidth = copy_bandwidth(1 << 30, repeats=3, device=device)
    bound = bandwidth / bytes_per_node / 1e6
    size = f"{args.nx}x{args.ny}"
    compiled = step_mlups(compiled_step(shape, dtype, device), shape, dtype, device, args.steps)
    records = [
        Record(f"lbm_step_compiled_{size}_{args.dtype}", compiled, "MLUPS", bound),
        Record(f"copy_bandwidth_{state_bytes >> 20}MiB", bandwidth / 1e9, "GB/s"),
        Record("copy_bandwidth_1GiB", dram_bandwidth / 1e9, "GB/s"),
        Record(f"bandwidth_bound_{bytes_per_node}B_per_node", bound, "MLUPS"),
    ]
    if not args.no_eager:
        eager = step_mlups(lbm_step, shape, dtype, device, max(10, args.steps // 20))
        records.append(Record(f"lbm_step_eager_{size}_{args.dtype}", eager, "MLUPS", bound))
    print(f"threads: {torch.get_num_threads()}, device: {device}")
    report(records, args.json)


if __name__ == "__main__":
    main()
