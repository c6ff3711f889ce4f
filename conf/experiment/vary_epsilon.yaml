# @package _global_
# The paper's sweep over the double gyre's oscillation amplitude eps, 0.025 <= eps <= 2.5
# (Sec. III), A and omega at their defaults; three seeds each, 18 jobs:
#   python -m migration.train -m +experiment=vary_epsilon
#   python -m migration.summarize outputs/multirun/double_gyre/vary_epsilon/<date>
#
# Stops on: a fixed budget, train.total_frames (train.stop_when_solved=false), then scores
# best.pt, the best validation return (the paper's "best model"), on the test set; a fixed
# budget, so that every eps trains alike: at large eps the separatrix sweeps far beyond the
# domain and the default route may not reach the 0.2 energy ratio. The bar (reported as frames
# and wall-clock to it, not stopped on) is the default double-gyre one with arrival allowed up
# to t_max.
hydra:
  sweep:
    dir: outputs/multirun/${flow.name}/vary_epsilon/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      flow.eps: 0.025,0.1,0.25,0.5,1.0,2.5
      seed: 0,1,2

train:
  total_frames: 600000
  stop_when_solved: false
  eval_every_frames: 10000  # for best.pt: the double gyre's every batch would cost 13 % more
  eval_snapshot_every: 0  # best.pt among the evaluations' policies alone, as in the paper

solved:
  max_energy_ratio: 0.2
  min_angle_correlation: 0.5
  max_arrival_time: 20.0
  min_success_rate: 1.0
