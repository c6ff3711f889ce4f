"""``python -m migration.record [flow.recording_duration=200 flow.stored_resolution=64 ...]``.

Finds, or produces, the recorded Rayleigh-Benard flow of the config ``flow`` (the producer and
the config: :mod:`migration.flows.rayleigh_benard`) and prints its path, size, Nusselt and
Reynolds numbers, u_rms and interpolation error.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from migration.cases import register_flows
from migration.checks import ConfigError
from migration.flows.lbm import SimulationDiverged
from migration.flows.rayleigh_benard import (
    CorruptRecording,
    RecordedRayleighBenardConfig,
    ensure_recording,
    metadata_path,
)

# --------------------------------------------------------------------------------- app
register_flows()  # flow=rayleigh_benard, the recorded flow's schema (migration.cases)


def summary_line(path: Path) -> str:
    meta = json.loads(metadata_path(path).read_text())
    error = meta.get("interpolation_error", {})
    between = error.get("between_snapshots", {}).get("velocity_rms", math.nan)
    return (
        f"recording {path} ({meta['size_mib']:.1f} MiB, {meta['snapshots']} snapshots over "
        f"{meta['duration_ff']:g} ff): Nu={meta['nusselt']['nusselt_hot']['mean']:.2f} "
        f"Re={meta['reynolds']['mean']:.0f} u_rms={meta['u_rms']:.3f}; interpolation error "
        f"(RMS / u_rms, between snapshots) {between:.2%}"
    )


@hydra.main(version_base=None, config_path="../conf", config_name="record")
def main(config: DictConfig) -> None:
    torch.set_num_threads(config.threads)
    debug = bool(config.get("debug", False))
    try:
        cfg: RecordedRayleighBenardConfig = OmegaConf.to_object(config.flow)
        started = time.perf_counter()
        path = ensure_recording(cfg, progress=config.progress)
        found_s = time.perf_counter() - started
    except (ConfigError, CorruptRecording, SimulationDiverged) as error:
        if debug:
            raise
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2 if isinstance(error, ConfigError) else 1)
    print(summary_line(path))
    print(f"ready in {found_s:.1f} s")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
