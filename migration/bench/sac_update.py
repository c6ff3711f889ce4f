"""``python -m migration.bench sac [--json FILE] [--quick]``: SAC updates per second.

For every network width, batch size and thread count asked for, one run builds the same SAC
loss several times, once per way of running an update, and measures them in interleaved
rounds (each round times ``--updates`` updates of every mode in turn), so that a neighbour's
burst on a shared machine slows all of them alike. Each figure is the median over the rounds.

Modes:

* ``eager``: :func:`migration.agents.sac.sac_update` with TorchRL's SACLoss and plain Adam;
* ``fused``: the same with Adam's fused kernel (``agent.fused_adam``);
* ``bf16``: ``fused`` under ``torch.autocast("cpu", torch.bfloat16)`` (matrix products in
  bfloat16; measured for reference, not offered as an option: see docs/benchmarks.md);
* ``compiled``: ``eager`` with the loss and its backward under ``torch.compile``
  (``agent.compile``, the training's default update); its compile time is reported as
  ``sac/compile_s/...``.

The limit of each figure is the update rate the same run's matrix products alone would allow:
the measured rate of ``torch.mm`` at the update's widest product, ``[batch, w] @ [w, w]``, in
FLOP/s, over the FLOP count of one update's products (as the profiler counts them).
Each mode is measured with every hidden-layer activation asked for (``--activations``,
``agent.activation``).
Records: ``sac/<mode>/2x<w>/<activation>/batch=<b>/threads=<t>`` in updates/s.

Beside the updates, the draw of each update's batch from the replay buffer, filled with
``--stored`` transitions shaped like the training's: ``sac/replay/<uniform|prioritized>/
batch=<b>/threads=<t>`` in ms a draw (for prioritized replay, with the update of the drawn
transitions' priorities, ``agent.priority_alpha``).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded

from migration.agents.replay import update_priorities
from migration.agents.sac import (
    ACTIVATIONS,
    SACConfig,
    make_actor,
    make_loss,
    make_optimizers,
    make_qvalue,
    make_update,
)
from migration.bench.arguments import ints_in, output_file, positive_int, thread_counts
from migration.bench.results import Record, command_line, emit
from migration.build import make_replay_buffer
from migration.machine import physical_memory_bytes

OBSERVATION_SIZE, ACTION_SIZE = 7, 2  # the double gyre's observation with the goal vector
MODES = ("eager", "fused", "bf16", "compiled")


def replay_batch(batch_size: int, generator: torch.Generator) -> TensorDict:
    """A replay batch ``[B]`` shaped like the training loop's (random values)."""

    def flags() -> torch.Tensor:
        return torch.zeros(batch_size, 1, dtype=torch.bool)

    return TensorDict(
        observation=torch.randn(batch_size, OBSERVATION_SIZE, generator=generator),
        action=torch.rand(batch_size, ACTION_SIZE, generator=generator) * 2 - 1,
        next=TensorDict(
            observation=torch.randn(batch_size, OBSERVATION_SIZE, generator=generator),
            reward=0.01 * torch.randn(batch_size, 1, generator=generator),
            done=flags(),
            terminated=flags(),
            truncated=flags(),
            batch_size=[batch_size],
        ),
        batch_size=[batch_size],
    )


def make_mode(
    mode: str, width: int, activation: str = "relu"
) -> Callable[[TensorDictBase], TensorDictBase]:
    """One update of the default agent at ``2 x width`` with ``activation``, run as ``mode``,
    with its target update (``SoftUpdate.step``)."""
    torch.manual_seed(0)
    cfg = SACConfig(
        hidden_sizes=[width, width],
        activation=activation,
        lr=1e-3,
        tau=0.05,
        alpha_init=0.005,
        fused_adam=mode in ("fused", "bf16"),
        compile=mode == "compiled",
    )
    action_spec = Bounded(-1.0, 1.0, shape=(ACTION_SIZE,))
    actor = make_actor(OBSERVATION_SIZE, action_spec, cfg.hidden_sizes, activation)
    qvalue = make_qvalue(OBSERVATION_SIZE, ACTION_SIZE, cfg.hidden_sizes, activation)
    loss, target_updater = make_loss(actor, qvalue, cfg)
    update = make_update(loss, make_optimizers(loss, cfg.lr, fused=cfg.fused_adam), cfg)

    def step(batch: TensorDictBase) -> TensorDictBase:
        autocast = (
            torch.autocast("cpu", dtype=torch.bfloat16)
            if mode == "bf16"
            else contextlib.nullcontext()
        )
        with autocast:
            out = update(batch)
        target_updater.step()
        return out

    return step


def update_flops(width: int, batch_size: int) -> int:
    """FLOPs of the matrix products of one eager update at ``2 x width``, batch ``B``."""
    update = make_mode("eager", width)
    batch = replay_batch(batch_size, torch.Generator().manual_seed(1))
    with torch.profiler.profile(with_flops=True) as profile:
        update(batch)
    return sum(event.flops for event in profile.key_averages() if event.flops)


def matmul_rate(width: int, batch_size: int, repeats: int) -> float:
    """FLOP/s of ``torch.mm`` of ``[B, w] @ [w, w]``, the median of ``repeats`` timings."""
    a, b = torch.randn(batch_size, width), torch.randn(width, width)
    calls = max(1, 2**24 // (batch_size * width * width))  # about 30 MFLOP per timing
    timings = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        for _ in range(calls):
            torch.mm(a, b)
        timings.append(time.perf_counter() - start)
    return 2 * batch_size * width * width * calls / statistics.median(timings[1:])


def measure(
    width: int,
    batch_size: int,
    threads: int,
    modes: list[str],
    rounds: int,
    updates: int,
    activation: str = "relu",
) -> list[Record]:
    """Interleaved rounds of every mode at one width, activation, batch size and thread count."""
    torch.set_num_threads(threads)
    # compiled code would be reused from the last measurement (another thread count): this one
    # compiles its own, once, before any mode is timed
    torch._dynamo.reset()
    tag = f"2x{width}/{activation}/batch={batch_size}/threads={threads}"
    generator = torch.Generator().manual_seed(0)
    batches = [replay_batch(batch_size, generator) for _ in range(4)]
    steps, records = {}, []
    for mode in modes:
        step = make_mode(mode, width, activation)
        start = time.perf_counter()
        step(batches[0].clone())  # the first call compiles
        if mode == "compiled":
            records.append(Record(f"sac/compile_s/{tag}", time.perf_counter() - start, "s"))
        for batch in batches:  # warm up
            step(batch.clone())
        steps[mode] = step
    seconds: dict[str, list[float]] = {mode: [] for mode in modes}
    for _ in range(rounds):
        for mode, step in steps.items():
            # the loss writes into its batch: each update gets an untouched copy, as the
            # training's gets a fresh draw (a compiled update is specialised on its keys)
            fresh = [batches[i % len(batches)].clone() for i in range(updates)]
            start = time.perf_counter()
            for batch in fresh:
                step(batch)
            seconds[mode].append((time.perf_counter() - start) / updates)
    ceiling = matmul_rate(width, batch_size, rounds) / update_flops(width, batch_size)
    for mode in modes:
        rate = 1.0 / statistics.median(seconds[mode])
        records.append(Record(f"sac/{mode}/{tag}", rate, "updates/s", ceiling))
    return records


def replay_draws(stored: int, batch_size: int, threads: int, rounds: int) -> list[Record]:
    """ms a replay batch ``[B]`` takes to draw from a buffer of ``stored`` transitions, for
    uniform and for prioritized replay (with its priority update), in interleaved rounds."""
    torch.set_num_threads(threads)
    generator = torch.Generator().manual_seed(0)
    buffers = {}
    for kind, alpha in (("uniform", 0.0), ("prioritized", 0.6)):  # 0.6: conf/agent/sac.yaml
        capacity = max(stored, SACConfig.buffer_size)  # the sampler's arrays at their default size
        cfg = SACConfig(batch_size=batch_size, buffer_size=capacity, priority_alpha=alpha)
        buffers[kind] = make_replay_buffer(cfg, "cpu")
        for start in range(0, stored, 65_536):
            buffers[kind].extend(replay_batch(min(65_536, stored - start), generator))
    draws = 20
    seconds: dict[str, list[float]] = {kind: [] for kind in buffers}
    for _ in range(rounds + 1):  # the first round warms up
        for kind, buffer in buffers.items():
            start = time.perf_counter()
            for _ in range(draws):
                batch = buffer.sample()
                update_priorities(buffer, batch.set("td_error", torch.rand(batch_size)))
            seconds[kind].append((time.perf_counter() - start) / draws)
    tag = f"batch={batch_size}/threads={threads}"
    return [
        Record(f"sac/replay/{kind}/{tag}", 1e3 * statistics.median(s[1:]), "ms")
        for kind, s in seconds.items()
    ]


# What --quick measures, and the defaults, of each option not given on the command line.
QUICK = {
    "widths": "16",
    "batches": "32",
    "threads": "1",
    "modes": "eager,fused",
    "activations": "relu",
    "rounds": 3,
    "updates": 4,
    "stored": 4096,
}
DEFAULTS = {
    "widths": "64,256",
    "batches": "256,1024",
    "threads": "1,2",
    "modes": ",".join(MODES),
    "activations": "relu,silu",
    "rounds": 7,
    "updates": 20,
    "stored": 600_000,
}


def replay_buffers_bytes(stored: int) -> int:
    """Bytes of the two replay buffers :func:`replay_draws` fills (a transition of
    :func:`replay_batch` and the prioritized sampler's two float64 trees per entry)."""
    one = replay_batch(1, torch.Generator().manual_seed(0))
    transition = sum(t.numel() * t.element_size() for t in one.values(True, True))
    return 2 * max(stored, SACConfig.buffer_size) * (transition + 16)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench sac", description=__doc__)
    parser.add_argument("--json", type=output_file, help="write the records to this file")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="tiny networks, a few updates: for each option not given, "
        + " ".join(f"--{k} {v}" for k, v in QUICK.items()),
    )

    def option(name: str, kind, what: str) -> None:
        parser.add_argument(f"--{name}", type=kind, help=f"{what} (default {DEFAULTS[name]})")

    option("widths", ints_in(1, 4096), "hidden layer widths (2 layers), as agent.hidden_sizes")
    option("batches", ints_in(1, 1_000_000), "replay batch sizes")
    option("threads", thread_counts, "torch intra-op thread counts")
    option("modes", str, f"some of {MODES}")
    option("activations", str, f"some of {tuple(ACTIVATIONS)}")
    option("rounds", positive_int, "interleaved rounds per figure")
    option("updates", positive_int, "updates per mode and round")
    option("stored", positive_int, "transitions in the replay buffer the draws are timed from")
    args = parser.parse_args(argv)
    preset = QUICK if args.quick else DEFAULTS  # an option given on the command line wins
    for name, value in preset.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    need, have = replay_buffers_bytes(args.stored), physical_memory_bytes()
    if need > 0.8 * have:
        parser.error(
            f"argument --stored: {str(args.stored)!r} is not allowed: replay buffers that fit "
            f"in memory: {need / 2**30:.3g} GiB asked, {have / 2**30:.3g} GiB here"
        )
    modes, activations = args.modes.split(","), args.activations.split(",")
    for asked, known, what in ((modes, MODES, "modes"), (activations, ACTIVATIONS, "activations")):
        unknown = sorted(set(asked) - set(known))
        if unknown:
            parser.error(f"unknown {what} {unknown}; choose from {tuple(known)}")
    records = []
    for threads in map(int, args.threads.split(",")):
        for batch_size in map(int, args.batches.split(",")):
            group = replay_draws(args.stored, batch_size, threads, args.rounds)
            for record in group:
                print(record, flush=True)
            records += group
        for width in map(int, args.widths.split(",")):
            for activation in activations:
                for batch_size in map(int, args.batches.split(",")):
                    group = measure(
                        width, batch_size, threads, modes, args.rounds, args.updates, activation
                    )
                    for record in group:
                        print(record, flush=True)
                    records += group
    print()
    emit(records, args.json, command_line("sac", argv))


if __name__ == "__main__":
    main()
