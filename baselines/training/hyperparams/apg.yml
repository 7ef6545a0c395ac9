# APG settings keyed by scenario; read by train.py --backend apg (baselines/training/apg.py, APGSpec).
# n_envs: game copies B of a batch (training seeds S .. S + B - 1, each continuing its own generator);
# iterations: actor updates, each on one window of the B copies (a whole episode without `window`);
# net: the shared actor's hidden layers (width units, depth layers, tanh; actions tanh-squashed into [-1, 1]);
# features: its input (SlotFeatures: agent_ids, sort_targets index/nearest/assigned, claims, target_acc: the
# targets' accelerations read back from the frame before);
# alpha: the smooth indicators' steepness (27), geometric from start to end over the first `ramp` share of the
# iterations, then held (the oracle's continuation);
# learning_rate, max_grad_norm: the actor's Adam step and the clip of its gradient's norm;
# window: null (backpropagate whole episodes) or h steps (SHAC: the graph is cut after each window and its cost
# bootstrapped by a critic V(s) of the global state, fitted on the windows' returns: critic width, depth,
# learning_rate, epochs); gamma: the discount of the windows' costs and bootstrap (1: the game's J);
# obs_grad: also follow the gradient through the policy's input; dtype: the torch env's (float32, float64);
# warm_start: null, {run: RUN_DIR} (an SB3 student's actor where the shapes match, or an APG run; the run's
# features replace the block's) or {clone: POLICY, episodes, epochs, batch_size, learning_rate} (its actions
# fitted first, on training seeds after the copies').
# The issue's first attempt (issue 40): 32 episodes a batch, a 2 x 128 tanh MLP with the accelerations, alpha 3 -> 100.
random: &base
  n_envs: 32
  iterations: 300
  net: {width: 128, depth: 2}
  features: {agent_ids: true, sort_targets: index, claims: false, target_acc: true}
  alpha: {start: 3.0, end: 100.0, ramp: 1.0}
  learning_rate: 1.0e-3
  max_grad_norm: 1.0
  window: null
  gamma: 1.0
  critic: {width: 128, depth: 2, learning_rate: 1.0e-3, epochs: 4}
  obs_grad: true
  warm_start: null
  dtype: float32
paper:
  <<: *base
small:
  <<: *base
large:
  <<: *base
  n_envs: 8

# train.py --backend apg --recipe NAME: one of these over the scenario's block (the variants of issue 40; their
# measurements are not made yet).
recipes:
  # SHAC (Xu et al. 2022): windows of 32 steps, a critic bootstrapping each window's end.
  shac: {window: 32, gamma: 0.99}
  shac_short: {window: 8, gamma: 0.99}
  # The net's width and depth.
  wide: {net: {width: 256, depth: 2}}
  deep: {net: {width: 128, depth: 3}}
  small_net: {net: {width: 64, depth: 2}}
  # The alpha schedule: flat at the oracle's last coverage steepness, a ramp over half the run, a soft start.
  alpha_flat: {alpha: {start: 100.0, end: 100.0, ramp: 1.0}}
  alpha_half: {alpha: {start: 3.0, end: 100.0, ramp: 0.5}}
  alpha_soft: {alpha: {start: 1.0, end: 30.0, ramp: 1.0}}
  # The inputs: without the read-back accelerations; the gradient through the dynamics only.
  no_acc: {features: {agent_ids: true, sort_targets: index, claims: false, target_acc: false}}
  no_obs_grad: {obs_grad: false}
  # Warm starts: the shipped student's actor (baselines/models/student/<scenario>, its features), a clone of greedy.
  warm_student: {warm_start: {run: "baselines/models/student/{scenario}"}}
  warm_greedy: {warm_start: {clone: greedy, episodes: 32, epochs: 100}}
