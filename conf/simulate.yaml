# python -m migration.simulate [flow.ra=1e6 flow.aspect_ratio=1 flow.resolution=96 ...]
defaults:
  - flow: rayleigh_benard
  - _self_

hydra:
  callbacks:
    start_guard:  # checks the output folder and remembers it before Hydra writes into it
      _target_: migration.hydra_start.StartGuard
  run:
    dir: outputs/simulate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/simulate-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
