# @package _global_
# Temperature as an observation in the recorded Rayleigh-Benard flow (Sec. IV,
# Fig-RB-training_withT): the paper's task with and without the fluid temperature at the agent
# in the observation; eight seeds each, 16 jobs (three could not tell a difference either way):
#   python -m migration.train -m +experiment=rb_temperature
#   python -m migration.summarize outputs/multirun/rayleigh_benard/rb_temperature/<date>
# The summary compares the two arms (summary_difference.csv, in summary.md): the difference of
# the means over the seeds of the test success, the energy ratio and the training return at
# fixed frames, each with its 95 % bootstrap interval.
# The recordings are produced on first use (python -m migration.record, and flow.seed=1 for the
# test set's; each about 20 minutes on this 2-core CPU); make them first so that parallel jobs
# do not wait for them one behind the other.
#
# Stops on: a fixed budget, train.total_frames (train.stop_when_solved=false), then scores
# best.pt, the best validation return (the paper's choice), on the test recording:
# the comparison is of training curves and of the policies at equal budgets, and the case's
# bar (half the releases arriving at a median energy ratio of 1/3) is reported, not stopped on.
# The budget, 250 000 frames, is two to six times the frames the default task takes to its bar
# (40 000-123 000 for seeds 0-2), so both arms train well past the rise of their returns; 16
# jobs of it fit the paper-scale reproduction's (conf/reproduce/full.yaml) hours here.
defaults:
  - override /flow: rayleigh_benard

hydra:
  sweep:
    dir: outputs/multirun/${flow.name}/rb_temperature/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      env.observe_temperature: false,true
      seed: 0,1,2,3,4,5,6,7

train:
  total_frames: 250000
  stop_when_solved: false
