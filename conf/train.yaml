# python -m migration.train [overrides]; schema: migration/schema.py (TrainConfig)
defaults:
  - train_schema
  - flow: double_gyre
  - agent: sac
  - override hydra/job_logging: none  # no empty train.log: progress goes to the terminal
  - _self_

seed: 0
device: cpu
resume: null  # a run folder: continue it from checkpoints/last.pt

hydra:
  output_subdir: ${hydra_subdir:${resume}}
  run:
    dir: ${run_dir:${resume},outputs/train/${flow.name}/${now:%Y-%m-%d_%H-%M-%S}}
  sweep:
    dir: outputs/multirun/${flow.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
