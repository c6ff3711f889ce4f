# @package _global_
# Lattice units at Mach 0.125 (k = 0.0722: 0.02 is 0.28 U, a time unit 0.0722 free-fall times):
# the recording is 2771 time units long, so the training span keeps the default's share of it
# (72 %), and the validation block follows it (2150-2621).
flow:
  units: lattice
  lattice_mach: 0.125
env:
  release_time_span: 2000.0
eval:
  test_episodes: 18  # the most that fit t_max apart in this recording
