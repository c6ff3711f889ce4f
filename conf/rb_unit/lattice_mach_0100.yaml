# @package _global_
# The default reading: lattice units at Mach 0.1 (k = 0.0577: 0.02 is 0.35 U, a time unit 0.0577
# free-fall times); the recording is 3464 time units long, the default training span 2500.
flow:
  units: lattice
  lattice_mach: 0.1
env:
  release_time_span: 2500.0
eval:
  test_episodes: 18  # the most that fit t_max apart at Mach 0.125: every arm tests as many
