# Per-task hyperparameters: the paper's Table 1, and FACMAC's training details where the paper is
# silent (shared/reference/facmac-training.md). CCFPG and FACMAC apply the entry of a known env id
# to every argument the user did not pass; explicit arguments always win. Any other env gets
# `default`. Keys are the algorithm's own argument names, so a tuned YAML has the same shape.

default: &mujoco
  policy: CCFPGPolicy         # MLP actors
  gamma: 0.99
  tau: 0.001
  actor_lr: 0.001
  critic_lr: 0.001
  comm_lr: 0.001
  batch_size: 100
  buffer_size: 1000000
  learning_starts: 1000       # FACMAC: updates start after 1,000 transitions...
  warmup_steps: 10000         # ...and the first 10,000 steps act uniformly at random
  train_freq: 1
  gradient_steps: 1
  message_dim: 3              # D
  attention_dim: 32           # D'
  action_noise_std: 0.1       # N(0, 0.1) on actions...
  message_noise_std: 0.1      # ...and on messages, while collecting
  net_arch: {actor: [400, 400], critic: [400, 400], encoder: [100]}
  rnn_hidden_dim: 64          # used by RecurrentPolicy only
  mixer_embed_dim: 64
  hypernet_layers: 2

MultiAgentHalfCheetah-2x3: *mujoco
MultiAgentHalfCheetah-6x1: *mujoco

predator_prey: &predator_prey
  <<: *mujoco
  # FACMAC's predator-prey setup: a GRU(64) actor unrolled over whole 25-step episodes, one
  # update per episode on 32 episodes from a buffer of 5,000 (batch and buffer count episodes).
  policy: RecurrentPolicy
  gamma: 0.85
  actor_lr: 0.01
  critic_lr: 0.01
  comm_lr: 0.01
  batch_size: 32
  buffer_size: 5000
  train_freq: [1, episode]
  gradient_steps: 1
  learning_starts: 800        # 32 episodes
  warmup_steps: 0
  message_dim: 2
  net_arch: {actor: [], critic: [64, 64], encoder: [32]}   # actor: Linear(64, 2) after the GRU
  rnn_hidden_dim: 64
  hypernet_layers: 1
  mlp_policy:                 # with policy="CCFPGPolicy": transitions, not episodes
    buffer_size: 125000       # the same 5,000 episodes of 25 steps
    train_freq: 1
    net_arch: {actor: [64, 64], critic: [64, 64], encoder: [32]}

PredatorPrey-3: *predator_prey
PredatorPrey-6: *predator_prey
PredatorPrey-9: *predator_prey
PredatorPrey-12:
  <<: *predator_prey
  message_dim: 6
