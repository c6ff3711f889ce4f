# @package _global_
# Random origins and destinations (Sec. III, Fig-traj_and_ecompare), as one goal-conditioned
# policy rather than the paper's 100 trainings: at every release the origin is drawn anew in the
# right half of the domain and the destination in the left half, and the vector to the goal is
# in the observation. Three seeds:
#   python -m migration.train -m +experiment=random_pairs
#   python -m migration.summarize outputs/multirun/double_gyre/random_pairs/<date>
# Each run ends with the evaluation on 100 held-out pairs (eval.pairs, the same pairs for every
# seed), against the naive agent of each: eval/metrics.json, eval/pairs.csv and the figures.
#
# Stops on: a fixed budget, train.total_frames (train.stop_when_solved=false); best.pt, the best
# mean return over the 20 validation pairs of the periodic evaluations (eval.validation_episodes,
# drawn with eval.pairs_seed + 1, apart from the held-out ones), is the policy evaluated. The bar is
# reported, not stopped on: 90 % of the validation pairs arriving, at a median energy ratio of
# 0.5 (some pairs lie along no current), in any direction of propulsion, within t_max.
hydra:
  sweep:
    dir: outputs/multirun/${flow.name}/random_pairs/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      seed: 0,1,2

env:
  start_box: [1.0, 0.0, 2.0, 1.0]  # [x0, y0, x1, y1]: the right half
  goal_box: [0.0, 0.0, 1.0, 1.0]  # the left half
  observe_goal: true
  random_start_fraction: 0.5  # half the releases at a drawn pair, half exploring starts

eval:
  validation_episodes: 20  # validation pairs of the periodic evaluations
  pairs: 100  # held-out pairs of the final evaluation
  pairs_seed: 0

train:
  total_frames: 2000000
  stop_when_solved: false
  eval_every_frames: 10000  # for best.pt: the double gyre's every batch would cost 13 % more
  eval_snapshot_every: 0  # best.pt among the evaluations' policies alone, as in the paper

solved:
  min_success_rate: 0.9
  max_energy_ratio: 0.5
  min_angle_correlation: -1.0
  max_arrival_time: 20.0
