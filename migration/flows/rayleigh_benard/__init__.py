"""The recorded Rayleigh-Benard flow: its config, its producer, its reader, the live flow.

``config`` is the schema of ``flow=rayleigh_benard``; ``producer`` finds or produces a
recording of the lattice Boltzmann solver (:mod:`migration.flows.lbm`) in a cache folder,
with the spin-up's ``stationarity`` check and the ``interpolation_check`` of what it stored;
``cache_files`` keys, names, writes and verifies its files; ``reader`` reads a recording back
as a :class:`RecordedFlow`; ``live`` lets the agents ride the solver itself instead
(docs/recording.md).
"""

from migration.flows.rayleigh_benard.cache_files import CorruptRecording, metadata_path
from migration.flows.rayleigh_benard.config import RecordedRayleighBenardConfig
from migration.flows.rayleigh_benard.live import LiveFlow
from migration.flows.rayleigh_benard.producer import ensure_recording
from migration.flows.rayleigh_benard.reader import RecordedFlow, load_recording, read_recording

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
