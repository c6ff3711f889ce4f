# python -m migration.reproduce tier=full: the paper-scale reproduction, every study at three
# seeds or more (five for the default tasks, eight per arm of the temperature study), in budgets
# that fit about four hours of a 2-core CPU with hydra/launcher=joblib (the recorded convection
# flow cached). Its report is docs/reproduction.md. The fields: conf/reproduce/quick.yaml.
description: "full (paper-scale, 3-8 seeds a study)"
overrides: []
studies:
  double_gyre:  # the paper's task with the defaults: stops at the bar
    seeds: [0, 1, 2, 3, 4]
    optimal: [--restarts, "8", --iterations, "100"]
  vary_A:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=150000]
  vary_epsilon:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=150000]
  vary_omega:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=150000]
  random_pairs:
    seeds: [0, 1, 2]
    overrides: [train.total_frames=600000]
  rayleigh_benard:  # the paper's task in the recorded flow: stops at the bar
    seeds: [0, 1, 2, 3, 4]
    optimal: [--restarts, "4", --iterations, "30"]
  rb_temperature:
    seeds: [0, 1, 2, 3, 4, 5, 6, 7]
    overrides: [train.total_frames=200000]
