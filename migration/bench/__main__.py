"""``python -m migration.bench {lbm,train} [--json FILE]``."""

from __future__ import annotations

import argparse
import importlib

SUITES = {
    "lbm": "migration.bench.lbm",  # MLUPS of the Rayleigh-Benard LBM step vs the bandwidth bound
    "train": "migration.bench.time_to_solved",  # wall-clock until the double gyre meets the bar
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench", description=__doc__)
    parser.add_argument("suite", choices=sorted(SUITES))
    args, rest = parser.parse_known_args(argv)
    importlib.import_module(SUITES[args.suite]).main(rest)


if __name__ == "__main__":
    main()
