# Per-task hyperparameters: the paper's Table 1, and FACMAC's training details where the paper is
# silent (shared/reference/facmac-training.md). CCFPG and FACMAC apply the entry of a known env id
# to every argument the user did not pass; explicit arguments always win. Any other env gets
# `default`. Keys are the algorithm's own argument names, so a tuned YAML has the same shape.
# A task's entry names its default recipe (`recipe`); the recipes are at the end of this file.

mujoco: &mujoco             # HalfCheetah's settings, and the base of every entry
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
  action_noise_correlation: 0.0  # ...drawn afresh each step (above 0: Ornstein-Uhlenbeck, this step-to-step correlation)
  param_noise_distance: 0.0   # no noise on the actors' parameters (above 0: drawn per episode, at this action distance)
  message_noise_std: 0.1      # ...and on messages, while collecting
  net_arch: {actor: [400, 400], critic: [400, 400], encoder: [100]}
  rnn_hidden_dim: 64          # used by RecurrentPolicy only
  mixer_embed_dim: 64
  hypernet_layers: 2
  # How the networks are trained. These are FACMAC's stabilisers as the paper inherits them; the
  # `paper` recipe keeps them, other recipes (below) change them.
  action_l2: 0.001            # weight of mean(a^2), a the tanh output, in the actor loss
  pre_tanh_l2: 0.0            # weight of mean(x^2), x the actor's pre-tanh output (MADDPG's code)
  attention_score_l2: 0.0     # weight of the attention scores' mean squared spread over senders
  adam_eps: 0.01              # Adam's eps, every component...
  comm_adam_eps: 0            # ...but the encoders and the aggregator, where set (0: the same)
  critic_adam_eps: 0          # ...and the critics and mixers, where set (0: the same)
  attention_init_gain: 1.0    # the attention's initial weights times this (1: nn.Linear's)
  attention_score: elementwise  # the paper's W_Q m^i * W_K m^j; dot: one scaled dot product per pair
  max_grad_norm: 0.5          # gradient-norm clip, every component
  critic_layer_norm: false    # LayerNorm after every hidden layer of the critics
  critic_state: false         # each agent's critic also sees the global state s (the paper: o_i only)
  zero_init_messages: false   # the actors' first-layer weights on m_agg start at 0 (the paper: nn.Linear's)
  recompute_messages: false   # the critic loss sees m_agg from today's encoders (the paper: as stored)
  n_critics: 1                # 2: twin critics and mixers, y from the smaller target Q_tot (TD3)
  mixer_state_norm: false     # the hypernetworks see the state normalised by running statistics
  policy_delay: 1             # critic updates per actor update (TD3: 2); targets move with the actors
  target_noise: 0.0           # std of the clipped noise on the target actions (TD3: 0.2)
  target_noise_clip: 0.5      # its clip
  recipe: paper

default:                      # any env without an entry of its own
  <<: *mujoco
  # Not the paper's: the recipe under which attended messages relay on a game that needs them and
  # the attention picks the sender each receiver needs (results/README.md, the relay game), where
  # the paper's does neither. recipe="paper" keeps the paper's.
  recipe: state_critics_dot

MultiAgentHalfCheetah-2x3:
  <<: *mujoco
  # Not the paper's: the recipe that won on this task (results/README.md, "Recipes"), for every
  # method alike. recipe="paper" (--set recipe=paper) trains with the paper's settings.
  recipe: state_critics
MultiAgentHalfCheetah-6x1:
  <<: *mujoco
  # Not the paper's: the recipe that won on this task too (results/README.md, "Recipes").
  recipe: state_critics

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

# Recipes: named sets of the training settings above, applied over a task's entry and under the
# arguments a user passes. `paper` changes nothing: the paper's Table 1 and FACMAC's stabilisers,
# bit for bit. A recipe other than `paper` is a departure from the paper's settings (README,
# "Recipes"); it applies to every algorithm alike, so comparisons stay fair.
recipes:
  paper: {}
  trainable: &trainable
    # MADDPG's penalty on the pre-tanh output instead of FACMAC's on the tanh output: its gradient
    # does not vanish where tanh saturates, so actors pushed to +-1 come back.
    action_l2: 0.0
    pre_tanh_l2: 0.01
    # TD3's remedies for a critic the actors exploit: twin critics (the smaller target Q_tot),
    # actors and targets updated every 2nd critic update, clipped noise on the target actions.
    n_critics: 2
    policy_delay: 2
    target_noise: 0.2
    # A critic that extrapolates less wildly to unseen actions, and mixing weights whose scale
    # does not follow the state's units (HalfCheetah's velocities).
    critic_layer_norm: true
    mixer_state_norm: true
    # Messages that learn: the encoders' and aggregator's gradients arrive through actors and
    # attention, orders of magnitude below eps = 0.01, which would scale their steps down as much.
    comm_adam_eps: 1.0e-8
  trainable_recompute: &trainable_recompute
    <<: *trainable
    # ...and critics fitted on today's messages: with encoders that move, the stored m_agg are as
    # far from today's as today's are from zero (results/observations/message_staleness.md), and
    # the actor loss would climb Q_i where it was never fitted. Nothing for FACMAC (no messages).
    recompute_messages: true
  state_critics: &state_critics
    <<: *trainable_recompute
    # ...and critics that know the game: each agent's critic also sees the state, Q_i(o_i, s, a_i,
    # m_i^agg), so its action-gradient can say that the messages should tell more, and its Adam
    # eps is 1e-8, so the small gradients of a reward that one agent's action moves by little are
    # not scaled down (results/README.md, the relay game). Not for lr 0.01 (predator-prey's):
    # there eps 1e-8 lets those critics stop the actors.
    critic_state: true
    critic_adam_eps: 1.0e-8
  state_critics_dot:
    <<: *state_critics
    # ...and an attention that can select: one scaled dot-product weight per pair of agents instead
    # of the paper's element-wise score, whose softmax per entry ranks the senders alike for every
    # receiver whose query has the same sign, so that no receiver can pick a sender of its own
    # (results/README.md, the relay game). Nothing for CCFPG w/o attention and FACMAC (no attention).
    attention_score: dot
  param_noise: &param_noise
    # The paper's settings, exploring with noise on the actors' parameters drawn once per episode,
    # at an RMS distance of 1 from the unperturbed actions, on top of the action noise: data of a
    # deviation kept for the episode teach predator-prey's critics the prey's direction where
    # step-wise noise does not (results/README.md, the thirteenth session).
    param_noise_distance: 1.0
  param_noise_pre_tanh: &param_noise_pre_tanh
    <<: *param_noise
    # ...and MADDPG's penalty on the pre-tanh output instead of FACMAC's on the tanh output: with
    # parameter noise the encoders start to move, and on one PredatorPrey-6 seed the messages then
    # grew until every action entry sat at the bounds (|pre-tanh| 130), where the tanh-side
    # penalty's gradient vanishes and this one's grows (results/README.md, the fourteenth session).
    action_l2: 0.0
    pre_tanh_l2: 0.01
  param_noise_pre_tanh_dot: &param_noise_pre_tanh_dot
    <<: *param_noise_pre_tanh
    # ...and the attention that can select (state_critics_dot's), where the element-wise score
    # left param_noise_pre_tanh's attention at ln 5 on PredatorPrey-6. There its messages carry
    # about a fifth of the return, though the attention's entropy and the encoders' move vary with
    # the CPU (results/README.md, the fourteenth and fifteenth sessions). Nothing for CCFPG w/o
    # attention and FACMAC (no attention): their runs are param_noise_pre_tanh's.
    attention_score: dot
  param_noise_pre_tanh_dot_comm_eps:
    <<: *param_noise_pre_tanh_dot
    # ...and Adam eps 1e-8 for the encoders and aggregator (trainable's): in the ablation on
    # PredatorPrey-6 (100,000 steps, 2 seeds) the attention's entropy then fell to 0.13-0.37 and
    # the encoders moved 7-8x their initial norm, at the return of param_noise_pre_tanh_dot. At
    # 300,000 steps one seed of three met every predator-prey target; on the other two each
    # receiver settled on one sender whose messages carry next to nothing (results/README.md, the
    # seventeenth session). Nothing for FACMAC (no messages): its runs are param_noise_pre_tanh's.
    comm_adam_eps: 1.0e-8
