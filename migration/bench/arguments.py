"""Argument types of the benchmarks' command lines: a value out of range is an argparse error
naming the option, before any measurement starts (the types shared with the other command lines
are :mod:`migration.arguments`')."""

from __future__ import annotations

import argparse
from collections.abc import Callable

from migration.arguments import (
    MAX_SEED,
    int_in,
    output_file,
    positive_int,
    positive_seconds,
    thread_count,
)

__all__ = [
    "MAX_SEED",
    "MAX_SEEDS",
    "int_in",
    "ints_in",
    "output_file",
    "positive_int",
    "positive_ints",
    "positive_seconds",
    "seeds",
    "thread_count",
    "thread_counts",
    "torch_device",
]

MAX_SEEDS = 10_000  # seeds one benchmark trains


def positive_ints(text: str) -> str:
    """A comma-separated list of integers >= 1, e.g. ``64,256``; returned as given (each
    suite splits it)."""
    for part in text.split(","):
        positive_int(part)
    return text


def ints_in(low: int, high: int) -> Callable[[str], str]:
    """The type of a comma-separated list of integers in ``low..high``; returned as given."""
    one = int_in(low, high)

    def parse(text: str) -> str:
        for part in text.split(","):
            one(part)
        return text

    parse.__name__ = f"ints_in_{low}_{high}"
    return parse


thread_counts = ints_in(1, 1024)  # torch intra-op thread counts


def seeds(text: str) -> str:
    """Seeds as ``0-4`` or ``0,3,7``, each in 0..2**63 - 1, at most :data:`MAX_SEEDS` of them;
    returned as given (``time_to_solved.parse_seeds`` expands it)."""
    count = 0
    for part in text.split(","):
        first, _, last = part.partition("-")
        try:
            low, high = int(first), int(last or first)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{part!r} is not a seed or a range a-b") from None
        if not 0 <= low <= high <= MAX_SEED:
            raise argparse.ArgumentTypeError(
                f"{part!r} is not allowed: seeds 0 <= a <= b <= 2**63 - 1"
            )
        count += high - low + 1
    if count > MAX_SEEDS:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: at most {MAX_SEEDS} seeds")
    return text


def torch_device(text: str) -> str:
    """``cpu``, or ``cuda[:N]`` where this torch has that CUDA device."""
    from migration.checks import ConfigError
    from migration.flows.lbm.rb_schema import check_device

    try:
        check_device(text)
    except ConfigError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text
