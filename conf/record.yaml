# python -m migration.record [flow.recording_duration=200 flow.stored_resolution=64 ...]
# Finds or produces the recorded Rayleigh-Benard flow of `flow` in flow.cache_dir
# (docs/recording.md); every flow field is typed and documented in
# migration/flows/rayleigh_benard/config.py (RecordedRayleighBenardConfig).
defaults:
  - flow: rayleigh_benard
  - _self_

threads: auto     # torch threads of the solver; auto: the cores idle at the start (load average)
progress: true    # the tqdm bar, in free-fall time
debug: false      # show tracebacks of config and recording errors

hydra:
  callbacks:
    start_guard:  # checks the output folder and remembers it before Hydra writes into it
      _target_: migration.hydra_start.StartGuard
  run:
    dir: outputs/record/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/record-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
