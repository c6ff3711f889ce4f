"""Argument types of the argparse command lines (``migration.open_loop``, the benchmarks of
:mod:`migration.bench`): a value out of range is an argparse error naming the option and what is
allowed, before any work starts."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

from migration.checks import MAX_SEED

MAX_THREADS = 1024  # torch intra-op threads, as train.threads allows


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def positive_int(text: str) -> int:
    """An integer >= 1 (a count, a size)."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: an integer >= 1")
    return value


def int_in(low: int, high: int) -> Callable[[str], int]:
    """The type of an integer in ``low..high``."""

    def parse(text: str) -> int:
        value = _integer(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not allowed: an integer in {low}..{high:.6g}"
            )
        return value

    parse.__name__ = f"int_in_{low}_{high}"
    return parse


def seed(text: str) -> int:
    """A random seed, 0..2**63 - 1."""
    value = _integer(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: a seed 0 <= seed <= 2**63 - 1")
    return value


thread_count = int_in(1, MAX_THREADS)  # torch intra-op threads


def positive_seconds(text: str) -> float:
    """A finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: a finite number > 0")
    return value


def output_file(text: str) -> str:
    """A file to write: not a folder, in a folder that exists and can be written into (checked
    before the work whose results it is to hold). Returned as given."""
    path = Path(text)
    if text.strip() == "" or path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: a file, not a folder")
    folder = path.parent
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(
            f"{text!r} is not allowed: its folder {folder} does not exist"
        )
    if not os.access(folder, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not allowed: its folder {folder} is not writable"
        )
    if path.exists() and not (path.is_file() and os.access(path, os.W_OK)):
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: a file that can be written")
    return text


def existing_folder(text: str) -> Path:
    """A folder that exists."""
    path = Path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed: an existing folder")
    return path
