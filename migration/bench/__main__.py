"""``python -m migration.bench {env,lbm,sac,train,peer} [--json FILE] [--quick]``, and
``python -m migration.bench report [--records DIR] [--out FILE]``."""

from __future__ import annotations

import argparse
import importlib

SUITES = {
    "env": "migration.bench.env_throughput",  # agent-steps/s of the env against the raw kernel
    "lbm": "migration.bench.lbm",  # MLUPS of the Rayleigh-Benard LBM step vs the bandwidth bound
    "sac": "migration.bench.sac_update",  # SAC updates/s: widths, batches, threads, compile
    "train": "migration.bench.time_to_solved",  # wall-clock until the double gyre meets the bar
    "peer": "migration.bench.peer",  # ours and Stable-Baselines3's SAC side by side to the bar
    "report": "migration.bench.report",  # docs/benchmarks.md from the suites' record files
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.bench", description=__doc__)
    parser.add_argument("suite", choices=sorted(SUITES))
    args, rest = parser.parse_known_args(argv)
    importlib.import_module(SUITES[args.suite]).main(rest)


if __name__ == "__main__":
    main()
