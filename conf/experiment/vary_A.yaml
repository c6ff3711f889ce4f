# @package _global_
# The paper's sweep over the double gyre's amplitude A (Sec. III, Fig-DG-variousA), eps and omega
# at their defaults, with the default A = 0.1 the others are compared with; three seeds each,
# 21 jobs:
#   python -m migration.train -m +experiment=vary_A
#   python -m migration.summarize outputs/multirun/double_gyre/vary_A/<date>
#
# Stops on: a fixed budget, train.total_frames (train.stop_when_solved=false), then scores
# best.pt, the policy of the best validation return (the paper's "best model"), on the test set
# of its flow (docs/evaluation.md). An energy ratio
# of 0.2 is not reachable in every flow: at A = 0.01 the fluid is nearly still and the naive
# agent's straight line is close to the cheapest route; at A = 1 the current (up to 5.7, 0.57 a
# step) carries the agent past the goal. Stopping at the bar would stop some jobs early and
# train others to the budget; a fixed budget trains every job alike. The bar below is the
# default double-gyre one with arrival allowed up to t_max: evaluations.csv and the summary
# report the frames and wall-clock to it where a flow allows it.
hydra:
  sweep:
    dir: outputs/multirun/${flow.name}/vary_A/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      flow.A: 0.01,0.05,0.08,0.1,0.12,0.2,1.0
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
