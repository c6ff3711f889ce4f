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
# a sweep (-m) run again into its own hydra.sweep.dir (say it on the command line): a job whose
# folder holds a finished run keeps it, one holding a checkpoint continues it, the others start
resume_jobs: false

train:
  # torch threads: MIGRATION_THREADS, which hydra.job.env_set below sets for each job from the
  # launcher (machine.threads_per_job: the CPUs shared among the jobs running at once), else 2
  threads: ${oc.decode:${oc.env:MIGRATION_THREADS,2}}

hydra:
  job:
    env_set:
      MIGRATION_THREADS: ${threads_per_job:${hydra.launcher}}
  output_subdir: ${hydra_subdir:${resume},${now:%Y-%m-%d_%H-%M-%S-%f}}
  callbacks:
    start_guard:  # checks the output folder and remembers it before Hydra writes into it
      _target_: migration.hydra_start.StartGuard
  run:
    dir: ${run_dir:${resume},outputs/train/${flow.name}/${now:%Y-%m-%d_%H-%M-%S}}
  sweep:
    dir: outputs/multirun/${flow.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
