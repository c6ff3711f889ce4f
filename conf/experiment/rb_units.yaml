# @package _global_
# The unit of the paper's numbers in the recorded Rayleigh-Benard flow (Sec. IV): the paper
# states none for its bound 0.02 or its times. The default reads them as lattice units of a
# solver at Mach 0.1; this study trains the same task read at Mach 0.075, 0.1 and 0.125 and in
# free-fall units (conf/rb_unit/: each fits its release span, t_max and test releases into the
# recording); three seeds each, 12 jobs:
#   python -m migration.train -m +experiment=rb_units
#   python -m migration.summarize outputs/multirun/rayleigh_benard/rb_units/<date>
# The summary's table and Fig-sweep-by-value give the energy ratio, the arrival time (in
# free-fall times, comparable across the units) and the success against the unit.
#
# Stops on: a fixed budget, train.total_frames (train.stop_when_solved=false), then scores
# best.pt, the best validation return (the paper's choice), on the test recording: every unit
# trains alike, and the case's bar is reported, not stopped on.
defaults:
  - override /flow: rayleigh_benard

hydra:
  sweep:
    dir: outputs/multirun/${flow.name}/rb_units/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      +rb_unit: lattice_mach_0075,lattice_mach_0100,lattice_mach_0125,free_fall
      seed: 0,1,2

train:
  total_frames: 600000
  stop_when_solved: false
