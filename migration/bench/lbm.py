"""``python -m migration.bench lbm [--json FILE] [--threads N] [--quick]``: MLUPS against the
tightest of a bandwidth bound and an arithmetic bound.

Measures, in one run:

* the copy bandwidth (bytes read + bytes written per second) of ``dst.copy_(src)`` where
  ``src`` and ``dst`` are each the size of one lattice state (14 haloed planes), which is
  what one step does: read one state, write the other; and, for reference, on 1 GiB (the
  rate of a lattice too large for the caches: two 512 x 256 states fit in this machine's);
* the bandwidth bound it implies for a D2Q9 + D2Q5 step, every population read once and
  written once: ``(9 + 5) * 2 * itemsize`` bytes per node update (112 B in float32);
* the arithmetic bound: the machine's float32 peak, measured as the best rate of
  ``torch.mm`` on square matrices (multiply-adds, 2 FLOPs each, on the same threads), over the
  FLOPs of one node update counted from the step as written (:func:`flops_per_node`);
* the million lattice-node updates per second (MLUPS) of the solver's step compiled and
  eager, and of the reference step (:func:`lbm_step`) compiled, each with the tightest of
  the two bounds as its limit.

Every figure is the best of several rounds, so that a neighbour's burst on a shared machine
does not decide it.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch import Tensor

from migration.bench.arguments import int_in, output_file, positive_int, thread_count, torch_device
from migration.bench.results import Record, command_line, emit
from migration.flows.lbm.layout import PaddedLayout
from migration.flows.lbm.rb_schema import memory_bytes
from migration.flows.lbm.solver import DTYPES
from migration.flows.lbm.stencils import POPULATIONS_PER_NODE
from migration.flows.lbm.step import (
    FusedStep,
    StepParameters,
    compiled_step,
    fused_stepper,
)
from migration.flows.lbm.units import LatticeUnits

ROUNDS = 10


def copy_bandwidth(nbytes: int, repeats: int, device: torch.device) -> float:
    """Bytes per second of ``dst.copy_(src)``, two float32 buffers of ``nbytes`` each.

    Counts the read and the write; the best of ``repeats`` copies.
    """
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


ARITHMETIC_OPS = ("aten.add.Tensor", "aten.sub.Tensor", "aten.mul.Tensor", "aten.div.Tensor")


def flops_per_node(layout: PaddedLayout, params: Tensor) -> float:
    """Floating-point operations of one node update of the solver's step on ``layout``,
    counted from the step as written: every elementwise add, subtract, multiply and divide
    of the loop over the nodes and of the halo fill, one per element it produces, over the
    ``ny * nx`` nodes.

    Counted on a trace of one eager step. Selections and negations are not counted, and a
    multiply and an add that the compiler may fuse count two, so that the arithmetic bound
    holds: the count is what the hardware has to execute at least.
    """
    from torch.fx.experimental.proxy_tensor import make_fx

    step = fused_stepper(layout, params.dtype, params.device, compiled=False)
    state = step.new_state(params.dtype, params.device)
    graph = make_fx(lambda a, b, p: step(a, b, p))(state, state.clone(), params)
    flops = 0
    for node in graph.graph.nodes:
        value = node.meta.get("val")
        if str(node.target) in ARITHMETIC_OPS and isinstance(value, Tensor):
            flops += value.numel()
    return flops / (layout.ny * layout.nx)


def matmul_peak(
    device: torch.device, sizes: tuple[int, ...] = (512, 1024, 2048), repeats: int = 10
) -> float:
    """The float32 peak, FLOP/s: the best rate of ``torch.mm`` of ``n x n`` matrices (``2 n^3``
    FLOPs: multiply-adds) over ``sizes``; the vendor's kernels run close to the peak of the
    fused multiply-add units, so this is a lower estimate of it."""
    best = 0.0
    for n in sizes:
        a, b = torch.rand(n, n, device=device), torch.rand(n, n, device=device)
        out = torch.empty(n, n, device=device)
        torch.mm(a, b, out=out)  # warm up
        for _ in range(repeats):
            _sync(device)
            start = time.perf_counter()
            torch.mm(a, b, out=out)
            _sync(device)
            best = max(best, 2 * n**3 / (time.perf_counter() - start))
    return best


def _parameters(shape: tuple[int, int], dtype: torch.dtype, device: torch.device) -> Tensor:
    """The step's parameters ``[9]`` at Ra = 1e8 with ``ny`` nodes across the height."""
    ny, _ = shape
    units = LatticeUnits(ra=1e8, pr=0.71, resolution=ny, mach=0.1)
    return StepParameters.from_units(units).as_tensor(dtype, device)


def _random_planes(
    shape: tuple[int, int], dtype: torch.dtype, device: torch.device
) -> tuple[list[Tensor], list[Tensor]]:
    """9 + 5 populations ``[ny, nx]`` of a moving state, seeded."""
    generator = torch.Generator().manual_seed(0)
    f = [1e-3 * torch.randn(*shape, generator=generator, dtype=dtype) for _ in range(9)]
    g = [0.1 * torch.randn(*shape, generator=generator, dtype=dtype) for _ in range(5)]
    return [p.to(device) for p in f], [p.to(device) for p in g]


def _best_rate(
    advance: Callable[[int], None], nodes: int, steps: int, device: torch.device
) -> float:
    """Best MLUPS over :data:`ROUNDS` rounds of ``advance(n)`` (after a warm-up)."""
    advance(3)  # compile and warm up
    per_round = max(1, steps // ROUNDS)
    best = 0.0
    for _ in range(ROUNDS):
        _sync(device)
        start = time.perf_counter()
        advance(per_round)
        _sync(device)
        best = max(best, nodes * per_round / (time.perf_counter() - start) / 1e6)
    return best


def reference_mlups(
    step: Callable, shape: tuple[int, int], dtype: torch.dtype, device: torch.device, steps: int
) -> float:
    """MLUPS of ``step`` (:func:`lbm_step` or compiled) on an ``[ny, nx]`` Ra = 1e8 state."""
    params = _parameters(shape, dtype, device)
    state = _random_planes(shape, dtype, device)

    def advance(n: int) -> None:
        nonlocal state
        for _ in range(n):
            state = step(*state, params)

    return _best_rate(advance, shape[0] * shape[1], steps, device)


def fused_mlups(
    step: FusedStep, layout: PaddedLayout, dtype: torch.dtype, device: torch.device, steps: int
) -> float:
    """MLUPS of ``step`` (compiled or eager), two states ``[14, size]`` swapped each step."""
    shape = (layout.ny, layout.nx)
    params = _parameters(shape, dtype, device)
    current, spare = step.new_state(dtype, device), step.new_state(dtype, device)
    f, g = _random_planes(shape, dtype, device)
    for plane, values in zip(current, f + g, strict=True):
        layout.cell(plane).copy_(values)

    def advance(n: int) -> None:
        nonlocal current, spare
        for _ in range(n):
            step(current, spare, params)
            current, spare = spare, current

    return _best_rate(advance, layout.ny * layout.nx, steps, device)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


QUICK = {"nx": 64, "ny": 32, "steps": ROUNDS}  # --quick, where the option is not given
DEFAULTS = {"nx": 512, "ny": 256, "steps": 400}
MAX_NODES_ACROSS = 1_000_000
# Lattice states held at once: two of the fused step, the random one they start from, the
# reference step's input and output, and the state-sized copy's two buffers.
STATES_HELD = 7


def _measure(args: argparse.Namespace, itemsize: int) -> tuple[list[Record], str, float, int]:
    """One run of every figure: (records, the tightest bound's name, FLOPs per node, bytes of
    a state)."""
    device, dtype = torch.device(args.device), DTYPES[args.dtype]
    shape = (args.ny, args.nx)
    layout = PaddedLayout(args.ny, args.nx, itemsize)
    bytes_per_node = POPULATIONS_PER_NODE * 2 * itemsize
    state_bytes = POPULATIONS_PER_NODE * layout.size * itemsize
    bandwidth = copy_bandwidth(state_bytes, repeats=50, device=device)
    bandwidth_bound = bandwidth / bytes_per_node / 1e6
    flops = flops_per_node(layout, _parameters(shape, dtype, device))
    peak = matmul_peak(device, sizes=(256,) if args.quick else (512, 1024, 2048))
    arithmetic_bound = peak / flops / 1e6
    bounds = {"bandwidth": bandwidth_bound, "arithmetic": arithmetic_bound}
    tightest = min(bounds, key=bounds.get)
    bound = bounds[tightest]
    size = f"{args.nx}x{args.ny}_{args.dtype}"
    state_mib = f"{state_bytes / 2**20:.1f}MiB".replace(".", "p")
    records = [
        Record(f"copy_bandwidth_state_sized_{state_mib}", bandwidth / 1e9, "GB/s"),
        Record(
            f"bandwidth_bound_{bytes_per_node}B_per_node_at_state_sized_copy",
            bandwidth_bound,
            "MLUPS",
        ),
        Record("matmul_peak_float32", peak / 1e9, "GFLOP/s"),
        Record("flops_per_node_update", flops, "FLOP"),
        Record(
            f"arithmetic_bound_{flops:.0f}_flop_per_node_at_matmul_peak", arithmetic_bound, "MLUPS"
        ),
        Record(f"tightest_bound_{tightest}", bound, "MLUPS"),
    ]
    if not args.quick:  # the compiled steps compile first: left out of the quick form
        dram_bandwidth = copy_bandwidth(1 << 30, repeats=3, device=device)
        records.append(Record("copy_bandwidth_1GiB", dram_bandwidth / 1e9, "GB/s"))
        fused = fused_stepper(layout, dtype, device)
        mlups = fused_mlups(fused, layout, dtype, device, args.steps)
        records.insert(0, Record(f"lbm_step_compiled_{size}", mlups, "MLUPS", bound))
        reference = compiled_step(shape, dtype, device)
        ref_mlups = reference_mlups(reference, shape, dtype, device, args.steps)
        records.append(Record(f"lbm_reference_step_compiled_{size}", ref_mlups, "MLUPS", bound))
    if not args.no_eager:
        eager_steps = max(ROUNDS, args.steps // 20)
        eager_step = fused_stepper(layout, dtype, device, compiled=False)
        eager = fused_mlups(eager_step, layout, dtype, device, eager_steps)
        records.append(Record(f"lbm_step_eager_{size}", eager, "MLUPS", bound))
    return records, tightest, flops, state_bytes


def _median_records(runs: list[list[Record]]) -> list[Record]:
    """Per figure, the median value and the median limit over the runs (same names, same
    order: a run's tightest bound may differ, so its name is the first run's)."""
    merged = []
    for same in zip(*runs, strict=True):
        limits = [r.limit for r in same if r.limit]
        merged.append(
            Record(
                same[0].name,
                statistics.median(r.value for r in same),
                same[0].unit,
                statistics.median(limits) if limits else None,
            )
        )
    return merged


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench lbm", description=__doc__)
    parser.add_argument("--json", type=output_file, help="write the records to this file")
    parser.add_argument(
        "--threads", type=thread_count, default=None, help="torch threads (default: all)"
    )
    across = int_in(1, MAX_NODES_ACROSS)
    parser.add_argument("--nx", type=across, help=f"nodes across (default {DEFAULTS['nx']})")
    parser.add_argument("--ny", type=across, help=f"nodes up (default {DEFAULTS['ny']})")
    parser.add_argument(
        "--steps", type=positive_int, help=f"steps timed (default {DEFAULTS['steps']})"
    )
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="float32")
    parser.add_argument("--device", type=torch_device, default="cpu")
    parser.add_argument("--no-eager", action="store_true", help="skip the eager step")
    parser.add_argument(
        "--runs", type=positive_int, default=1, help="repeat every figure, report the medians"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="the eager step only, and where not given a 64 x 32 lattice and "
        f"{QUICK['steps']} steps",
    )
    args = parser.parse_args(argv)
    preset = QUICK if args.quick else DEFAULTS  # an option given on the command line wins
    for name, value in preset.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    itemsize = torch.empty((), dtype=DTYPES[args.dtype]).element_size()
    need = STATES_HELD * POPULATIONS_PER_NODE * (args.nx + 2) * (args.ny + 2) * itemsize
    need += 0 if args.quick else 2 << 30  # the two buffers of the copy of 1 GiB
    have = memory_bytes(args.device)
    if need > 0.8 * have:
        parser.error(
            f"argument --nx, --ny: {args.nx} x {args.ny} is not allowed: a lattice that fits "
            f"in memory: {need / 2**30:.3g} GiB asked, {have / 2**30:.3g} GiB here"
        )
    if args.threads:
        torch.set_num_threads(args.threads)
    runs = [_measure(args, itemsize) for _ in range(args.runs)]
    records, tightest, flops, state_bytes = runs[0]
    if args.runs > 1:
        records = _median_records([run[0] for run in runs])
    print(
        f"threads: {torch.get_num_threads()}, device: {args.device}; limit = the tightest bound, "
        f"{tightest}: bandwidth = copy bandwidth on a {state_bytes / 2**20:.1f} MiB "
        f"state-sized buffer / {POPULATIONS_PER_NODE * 2 * itemsize} B per node update; "
        f"arithmetic = torch.mm's float32 rate / {flops:.0f} FLOPs per node update"
        + (f"; each figure the median of {args.runs} runs" if args.runs > 1 else "")
    )
    emit(records, args.json, command_line("lbm", argv))


if __name__ == "__main__":
    main()
