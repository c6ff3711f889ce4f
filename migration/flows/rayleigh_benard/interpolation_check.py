"""How far the stored recording is from the solver's full field, in space and in time.

The producer keeps probes of the solver's full-resolution field while it records
(:mod:`migration.flows.rayleigh_benard.producer`); :func:`interpolation_error` compares the
stored recording read at random points with the probes, for the recording's metadata.
"""

from __future__ import annotations

from typing import Any

import torch

from migration.flows.rayleigh_benard.reader import RecordedFlow

ERROR_POINTS = 4096  # random points per probe of the interpolation error


def interpolation_error(
    stored: RecordedFlow, probes: list[dict[str, Any]], u_rms: float, interval: float
) -> dict[str, Any]:
    """Error of the stored recording against the solver's full-resolution field.

    For each probe (the solver's field at snapshot ``s`` or at ``s + 1/2`` interval),
    ``ERROR_POINTS`` uniformly random points of the domain are read from the stored recording
    at that time and from the probe field (bilinear on the full lattice, same wall treatment).
    Reported: ``|u_stored - u_full|`` as RMS, 99th percentile and maximum over the points, as a
    fraction of ``u_rms``; the same for ``T`` in units of the wall difference; separately at
    snapshot times (spatial downsampling and the stored dtype only) and half-way between
    (plus the linear interpolation in time).
    """
    if not probes:
        return {}
    reference = RecordedFlow(
        torch.stack([p["velocity"] for p in probes]),
        torch.stack([p["temperature"] for p in probes]),
        torch.arange(len(probes), dtype=torch.float64),
    )
    generator = torch.Generator().manual_seed(0)
    result: dict[str, Any] = {"points_per_probe": ERROR_POINTS, "u_rms": u_rms}
    for label, fraction in (("at_snapshots", 0.0), ("between_snapshots", 0.5)):
        chosen = [i for i, p in enumerate(probes) if p["fraction"] == fraction]
        if not chosen:
            continue
        frame = torch.tensor(chosen).float().repeat_interleave(ERROR_POINTS)  # [P M]
        snapshot = torch.tensor([probes[i]["snapshot"] for i in chosen])
        t_stored = ((snapshot + fraction) * interval).repeat_interleave(ERROR_POINTS)
        pos = torch.rand(frame.numel(), 2, generator=generator) * torch.tensor(
            [stored.length, stored.height]
        )
        du = (stored.velocity(pos, t_stored) - reference.velocity(pos, frame)).norm(dim=-1)
        dtemp = (stored.temperature(pos, t_stored) - reference.temperature(pos, frame)).abs()
        result[label] = {
            "probes": len(chosen),
            "velocity_rms": float(du.square().mean().sqrt()) / u_rms,
            "velocity_p99": float(du.quantile(0.99)) / u_rms,
            "velocity_max": float(du.max()) / u_rms,
            "temperature_rms": float(dtemp.square().mean().sqrt()),
            "temperature_p99": float(dtemp.quantile(0.99)),
        }
    return result
