# @package _global_
# The task in lattice units of a solver at Mach 0.075 (k = 0.0433: 0.02 is 0.46 U, a time unit
# 0.0433 free-fall times): the recording is 4619 time units long, so the training span keeps
# the default's share of it (72 %), and the validation block follows it (3450-4469).
flow:
  units: lattice
  lattice_mach: 0.075
env:
  release_time_span: 3300.0
eval:
  test_episodes: 18  # the most that fit t_max apart at Mach 0.125: every arm tests as many
