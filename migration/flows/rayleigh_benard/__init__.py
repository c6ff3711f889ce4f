"""The recorded Rayleigh-Benard flow: its config, its producer, its reader, the live flow.

``producer`` finds or produces a recording of the lattice Boltzmann solver
(:mod:`migration.flows.lbm`) in a cache folder; ``reader`` reads it back as a
:class:`RecordedFlow`; ``live`` lets the agents ride the solver itself (docs/recording.md).
"""

from migration.flows.rayleigh_benard.live import LiveFlow
from migration.flows.rayleigh_benard.producer import (
    RecordedRayleighBenardConfig,
    ensure_recording,
)
from migration.flows.rayleigh_benard.reader import (
    CorruptRecording,
    RecordedFlow,
    load_recording,
    metadata_path,
    read_recording,
)

__all__ = [
    "CorruptRecording",
    "LiveFlow",
    "RecordedFlow",
    "RecordedRayleighBenardConfig",
    "ensure_recording",
    "load_recording",
    "metadata_path",
    "read_recording",
]
