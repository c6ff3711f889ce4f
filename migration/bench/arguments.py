"""Argument types of the benchmarks' command lines: a value out of range is an argparse error
naming the option, before any measurement starts."""

from __future__ import annotations

import argparse
import math

MAX_SEED = 2**63 - 1  # torch.manual_seed takes a 64-bit integer
MAX_SEEDS = 10_000  # seeds one benchmark trains


def positive_int(text: str) -> int:
    """An integer >= 1 (a count, a size)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: an integer >= 1")
    return value


def positive_ints(text: str) -> str:
    """A comma-separated list of integers >= 1, e.g. ``64,256``; returned as given (each
    suite splits it)."""
    for part in text.split(","):
        positive_int(part)
    return text


def positive_seconds(text: str) -> float:
    """A finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: a finite number > 0")
    return value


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
