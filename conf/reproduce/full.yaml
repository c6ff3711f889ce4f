# python -m migration.reproduce tier=full: the paper-scale reproduction, every study at three
# seeds or more (five for the default tasks, eight per arm of the temperature study), in budgets
# that fit about four hours of a 2-core CPU with hydra/launcher=joblib (the recorded convection
# flow cached). Its report is docs/reproduction.md. The fields: conf/reproduce/quick.yaml.
# The sweeps train 200 000 frames a job, past where the default task meets its bar (seed 0 at
# 112 640 frames, seed 4 at 225 280) and the paper's training returns plateau (Fig-DG-training:
# "for timesteps larger than 100 000"): a third of the sweeps' own 600 000, which 57 jobs of
# would take some 8 hours here. The least-energy bound is of each test episode; its
# energy-time curve (python -m migration.optimal's default) is left to docs/optimal.md.
description: "full (paper-scale, 3-8 seeds a study)"
overrides: []
studies:
  double_gyre:  # the paper's task with the defaults: stops at the bar
    seeds: [0, 1, 2, 3, 4]
    optimal: [--restarts, "8", --curve-points, "0"]
  vary_A:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=200000]
  vary_epsilon:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=200000]
  vary_omega:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=200000]
  random_pairs:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=500000]
  rayleigh_benard:  # the paper's task in the recorded flow: stops at the bar
    seeds: [0, 1, 2, 3, 4]
    optimal: [--restarts, "4", --curve-points, "0"]
  rb_temperature:  # at its experiment's own budget (conf/experiment/rb_temperature.yaml)
    seeds: [0, 1, 2, 3, 4, 5, 6, 7]
