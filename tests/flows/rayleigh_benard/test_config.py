"""The recorded flow's config: bad fields refused by name, the defaults."""

from __future__ import annotations

import math

import pytest

from migration.checks import ConfigError
from migration.flows.rayleigh_benard import RecordedRayleighBenardConfig

BAD_VALUES = [
    ("spinup", -1.0),
    ("spinup", math.nan),
    ("interval", 0.0),
    ("interval", math.inf),
    ("recording_duration", 0.0),
    ("recording_duration", 10.025),  # not a whole number of 0.05 intervals
    ("stored_resolution", 96),  # 256 / 96 is not whole
    ("stored_resolution", 512),  # finer than the lattice
    ("stored_dtype", "int8"),
    ("cache_dir", ""),
    ("recording_path", ""),
    ("units", "furlongs"),
    ("lattice_mach", 0.0),
    ("lattice_mach", math.nan),
]


@pytest.mark.parametrize(("field", "value"), BAD_VALUES, ids=[f"{f}={v}" for f, v in BAD_VALUES])
def test_bad_recording_fields_are_refused_by_name(field, value):
    cfg = RecordedRayleighBenardConfig(**{field: value})
    with pytest.raises(ConfigError, match=f"^flow.{field}=") as error:
        cfg.check()
    assert "\n" not in str(error.value)


def test_the_defaults_pass_and_count_their_snapshots():
    cfg = RecordedRayleighBenardConfig()
    cfg.check()
    assert cfg.snapshots == round(cfg.recording_duration / cfg.interval) + 1
