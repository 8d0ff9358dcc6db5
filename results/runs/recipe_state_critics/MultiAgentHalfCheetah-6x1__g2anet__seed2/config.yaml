env: MultiAgentHalfCheetah-6x1
algo: g2anet
seed: 2
timesteps: 100000
eval_every: null
eval_episodes: 10
checkpoint_every: 10000
n_envs: 1
settings:
  recipe: state_critics
hyperparameters:
  policy: CCFPGPolicy
  gamma: 0.99
  tau: 0.001
  actor_lr: 0.001
  critic_lr: 0.001
  comm_lr: 0.001
  batch_size: 100
  buffer_size: 1000000
  learning_starts: 1000
  warmup_steps: 10000
  train_freq: 1
  gradient_steps: 1
  message_dim: 3
  attention_dim: 32
  action_noise_std: 0.1
  action_noise_correlation: 0.0
  param_noise_distance: 0.0
  message_noise_std: 0.1
  net_arch:
    actor:
    - 400
    - 400
    critic:
    - 400
    - 400
    encoder:
    - 100
  rnn_hidden_dim: 64
  mixer_embed_dim: 64
  hypernet_layers: 2
  action_l2: 0.0
  pre_tanh_l2: 0.01
  attention_score_l2: 0.0
  adam_eps: 0.01
  comm_adam_eps: 1.0e-08
  critic_adam_eps: 1.0e-08
  attention_init_gain: 1.0
  attention_score: elementwise
  max_grad_norm: 0.5
  critic_layer_norm: true
  critic_state: true
  zero_init_messages: false
  recompute_messages: true
  n_critics: 2
  mixer_state_norm: true
  policy_delay: 2
  target_noise: 0.2
  target_noise_clip: 0.5
  recipe: state_critics
  critic_attention_dim: 32
  gumbel_temperature: 1.0
