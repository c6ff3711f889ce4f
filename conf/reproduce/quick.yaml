# python -m migration.reproduce tier=quick: every study of the paper, small. One or two seeds
# and a fraction of the frames of the paper-scale tier (full.yaml): a check that the whole
# reproduction runs and a first look at its numbers, in about half an hour on a 2-core CPU (the
# recorded convection flow cached). Every row of its report says it is of this tier.
#
# A study: the seeds it trains (each a job per swept value), the overrides of its jobs (after
# its experiment's own, conf/experiment/), optionally the swept values it takes in place of its
# experiment's (`sweep`), and the arguments of `python -m migration.optimal` run on each of its
# jobs after training (`optimal`; none: not run).
description: quick (fewer seeds and frames than the paper's; not for quoting)
overrides: []  # given to every job of every study
studies:
  double_gyre:  # the paper's task with the defaults: stops at the bar (conf/flow/double_gyre.yaml)
    seeds: [0, 1]
    overrides: [train.total_frames=150000]
    optimal: [--restarts, "2", --curve-points, "0"]
  vary_A:  # a fifth of a default training: the sweeps' rows are a smoke test here
    seeds: [0]
    overrides: [train.total_frames=30000]
  vary_epsilon:
    seeds: [0]
    overrides: [train.total_frames=30000]
  vary_omega:
    seeds: [0]
    overrides: [train.total_frames=30000]
  random_pairs:
    seeds: [0]
    overrides: [train.total_frames=100000]
  rayleigh_benard:  # the paper's task in the recorded flow: stops at the bar
    seeds: [0]
    overrides: [train.total_frames=150000]
    optimal: [--restarts, "2", --curve-points, "0"]
  rb_temperature:
    seeds: [0]
    overrides: [train.total_frames=30000]
