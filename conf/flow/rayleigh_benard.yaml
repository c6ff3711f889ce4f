# The paper's Section IV case: 2D Rayleigh-Benard, Pr = 0.71, Ra = 1e8, L = 2H.
# Every field is typed and documented in migration/flows/lbm/rb_schema.py (the solver) and
# migration/flows/recording.py (the recording; python -m migration.simulate ignores those).
defaults:
  - rayleigh_benard_schema
  - _self_

name: rayleigh_benard
ra: 1.0e8
pr: 0.71
aspect_ratio: 2.0
resolution: 256      # nodes across H: ~4.9 nodes across the thermal boundary layer H/(2 Nu)
mach: 0.2            # free-fall velocity / lattice sound speed (local |u| stays below ~0.06 lu)
dtype: float32
device: cpu
compile: true
duration: 200.0      # free-fall times (python -m migration.simulate)
average_from: 50.0
sample_every: 0.1
check_every: 200
write_every: 10.0     # interim observables.json, timeseries.csv, fields.pt, snapshot.png
seed: 0
# --- the recording (python -m migration.record, training): free-fall times
spinup: 100.0             # run from the conductive start before the first snapshot
interval: 0.05            # between snapshots
recording_duration: 200.0 # recorded span: snapshots at 0, interval, ..., recording_duration
stored_resolution: 64     # nodes across H in the stored fields (resolution / even k)
stored_dtype: float16
cache_dir: outputs/recordings
recording_path: null      # a recording file to use instead (its key must match)
velocity_scale: 1.0       # k: the flow read is u = k u_ff(x, k t)
