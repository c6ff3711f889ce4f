# SAC hyper-parameters the paper's authors report in later work
defaults:
  - sac_schema

name: sac_paper
hidden_sizes: [256, 256]
lr: 3.0e-4
gamma: 0.99
tau: 0.005
batch_size: 256
buffer_size: 1000000
alpha_init: 1.0
target_entropy: -2.0
updates_per_frame: 1.0
