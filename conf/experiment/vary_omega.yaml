# @package _global_
# The paper's sweep over the double gyre's angular frequency omega, 0.2pi/10 <= omega <= 2pi
# (Sec. III), A and eps at their defaults; three seeds each, 18 jobs. The values are
# 0.2pi/10, 0.5pi/10, 2pi/10 (the default), 5pi/10, pi and 2pi:
#   python -m migration.train -m +experiment=vary_omega
#   python -m migration.summarize outputs/multirun/double_gyre/vary_omega/<date>
#
# Stops on: a fixed budget, train.total_frames (train.stop_when_solved=false), then scores
# best.pt, the best validation return (the paper's "best model"), on the test set; a fixed
# budget, so that every omega trains alike; the bar (reported as frames and wall-clock to it,
# not stopped on) is the default double-gyre one with arrival allowed up to t_max.
hydra:
  sweep:
    dir: outputs/multirun/${flow.name}/vary_omega/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      flow.omega: 0.06283185307179587,0.15707963267948966,0.6283185307179586,1.5707963267948966,3.141592653589793,6.283185307179586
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
