"""The tiny recording the producer's tests and the ``migration.record`` app's tests make."""

from __future__ import annotations

from pathlib import Path

from migration.flows.rayleigh_benard import RecordedRayleighBenardConfig

# A recording of seconds: a 16 x 32 lattice, 1 free-fall time of spin-up, 11 snapshots.
TINY = dict(
    ra=1e4,
    resolution=16,
    aspect_ratio=2.0,
    mach=0.2,
    compile=False,
    spinup=1.0,
    recording_duration=1.0,
    interval=0.1,
    stored_resolution=8,
)
TINY_OVERRIDES = [f"flow.{name}={str(value).lower()}" for name, value in TINY.items()]


def tiny(cache: Path, **overrides) -> RecordedRayleighBenardConfig:
    return RecordedRayleighBenardConfig(**{**TINY, "cache_dir": str(cache), **overrides})
