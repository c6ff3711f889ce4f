# SAC tuned for wall-clock on a 2-core CPU (docs/choices.md)
defaults:
  - sac_schema

name: sac
hidden_sizes: [256, 256]
lr: 1.0e-3
gamma: 0.99
tau: 0.05
batch_size: 256
buffer_size: 1000000
alpha_init: 0.005
target_entropy: -2.0
updates_per_frame: 0.0625
priority_alpha: 0.6  # prioritized replay, priority_beta 0.4 (docs/choices.md)
compile: true  # torch.compile'd loss and backward: needs a C++ compiler (docs/choices.md)
