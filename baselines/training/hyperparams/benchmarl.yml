# BenchMARL settings keyed by scenario; read by train.py --backend benchmarl (baselines/training/benchmarl.py).
# n_envs: game copies; n_steps: steps of each copy per iteration (an iteration collects n_envs·n_steps
# env-steps, BenchMARL's "frames"); n_timesteps: agent-steps per run (as SB3's shared mode counts them);
# reward_scale: the factor on the team reward the learner sees (J is scored on the env's own cost);
# unit_box: the learner sees the observation and the state mapped onto [-1, 1] from their boxes (the role of
# SB3's VecNormalize of the observations; the physical units reach 64 km/h on `small`);
# reward: what each agent is paid, team (the shipped blocks) or difference (its difference reward);
# features: what the policy sees besides the observation (PursuitEvasionTask's, from the observations alone:
# agent_ids, sort_targets, claims, target_acc as SlotFeatures'; target_acc read from two frames by an
# ObservationReader); none in the shipped blocks;
# normalize_advantage: standardise each minibatch's advantages, as SB3 does (BenchMARL's MAPPO and IPPO do not);
# lr_schedule: constant (BenchMARL's) or linear (lr decays to 0 over the run, as SB3's lin_ schedules);
# experiment / algorithm / model: BenchMARL's ExperimentConfig, Mappo/IppoConfig and MlpConfig fields, over
# BenchMARL's own yaml defaults. Why these differ from BenchMARL's defaults: docs/clients.md, "Settings that learn".
random: &shipped
  n_envs: 16
  n_steps: 180
  # SB3's budget on the task (ppo.yml; the ppo entry's agent-steps): 8 M on random and paper, 2 M on small, 1 M on large.
  n_timesteps: 8.0e+6
  reward_scale: 0.05
  unit_box: true
  normalize_advantage: true
  # Since 2026-12-18 (issue 24, 3 dev seeds each on `small` at 2 M agent-steps): the learning rate decays linearly
  # and the entropy bonus is 0.01. Best dev J 95.8 +- 2.6 and last 96.9 +- 3.7 with the scale held at 0.46, where the
  # settings before (recipe `before`, seeds 100 and 200) reached 104.8 +- 4.3 and drifted back to 108.1, the scale at 0.07.
  lr_schedule: linear
  experiment: &experiment
    lr: 3.0e-4
    gamma: 0.995
    on_policy_n_minibatch_iters: 5
    on_policy_minibatch_size: 960
    clip_grad_val: 0.5
  algorithm:
    # A TanhNormal: samples stay in [-1, 1], so no clip hides the scale from the gradient, and its entropy
    # (with tanh's Jacobian) falls as samples pile up at the edges, so the entropy bonus pulls them back.
    use_tanh_normal: true
    entropy_coef: 0.01
    lmbda: 0.95
    scale_mapping: biased_softplus_0.5
  model:
    num_cells: [128, 128]
paper: *shipped
small:
  <<: *shipped
  n_steps: 60
  n_timesteps: 2.0e+6
# As ppo.yml's large block: 8 copies of 16 agents, 180 steps each an iteration, 1 M agent-steps (44 iterations), and
# minibatches of SB3's 3,840 agent-steps (240 frames of 16 agents, 6 an epoch; random's 960 frames are 3,840 of 4).
large:
  <<: *shipped
  n_envs: 8
  n_timesteps: 1.0e+6
  experiment:
    <<: *experiment
    on_policy_minibatch_size: 240

# train.py --recipe NAME: one of these over the scenario's block.
recipes:
  # What SB3's shipped PPO sees (ppo.yml: agent_ids, sort_targets assigned): each agent's one-hot index and its
  # Hungarian-assigned target's block first (baselines.policies.features.SlotFeatures, from the observation alone).
  # Without them a shared policy sees the team's targets in index order and no way to tell the agents apart.
  assigned_ids:
    features: {agent_ids: true, sort_targets: assigned}
  # The same, and each agent paid its difference reward D_i = G - G_-i (ppo.yml's reward: difference) instead of
  # the team's: SB3's whole set of what its shared policy sees and is paid.
  assigned_ids_difference:
    features: {agent_ids: true, sort_targets: assigned}
    reward: difference
  # SB3's shipped block as BenchMARL has knobs for it (ppo.yml's random): its features and difference reward, 32
  # copies, its learning rate 5e-4 decayed linearly, and its action distribution (an unbounded Normal starting at
  # scale 0.3, clipped into the box, entropy bonus 0.003); its 5 epochs of 960-frame (3,840 agent-step)
  # minibatches as the block. The reward stays the fixed 0.05 (VecNormalize's running scale has no knob here).
  # On `large` SB3 runs 8 copies (of 16 agents), so there this is not SB3's block: 32 copies make 11 iterations of 1 M.
  # Measured 2026-12-24 with IPPO, best dev J against the shipped block's (docs/results.md): `random` 83.1 +- 5.6
  # (5 seeds) against 151.4 +- 11.0, `paper` 91.1 +- 2.0 (5 seeds) against 216.4 +- 8.6, but `small` 108.6 +- 6.5
  # (3 seeds) against 97.6 +- 3.2. Not the shipped block (yet): the board's entries were trained with that.
  sb3_block:
    n_envs: 32
    features: {agent_ids: true, sort_targets: assigned}
    reward: difference
    lr_schedule: linear
    experiment: {<<: *experiment, lr: 5.0e-4}
    algorithm: {use_tanh_normal: false, entropy_coef: 0.003, lmbda: 0.95, scale_mapping: biased_softplus_0.3}
  # Issue 24's candidates against the collapse of the earlier settings' exploration on `small` (scale 0.50 -> 0.04
  # by 2 M agent-steps while the clip fraction climbs to 0.2): one change each over them, for the dev seeds to
  # choose; `entropy_lr_decay` won and is the shipped block since 2026-12-18. Each recipe states both changed
  # keys, so it means what it meant when it was measured.
  # The settings before: a constant learning rate and an entropy bonus of 0.001.
  before:
    lr_schedule: constant
    algorithm: {use_tanh_normal: true, entropy_coef: 0.001, lmbda: 0.95, scale_mapping: biased_softplus_0.5}
  # The learning rate decayed linearly to 0 over the run, as SB3's lin_ schedules.
  lr_decay:
    lr_schedule: linear
    algorithm: {use_tanh_normal: true, entropy_coef: 0.001, lmbda: 0.95, scale_mapping: biased_softplus_0.5}
  # Ten times the entropy bonus.
  entropy:
    lr_schedule: constant
    algorithm: {use_tanh_normal: true, entropy_coef: 0.01, lmbda: 0.95, scale_mapping: biased_softplus_0.5}
  # Both: the bonus keeps the scale up (0.44 against 0.07), the decay damps the late drift (the shipped block).
  entropy_lr_decay:
    lr_schedule: linear
    algorithm: {use_tanh_normal: true, entropy_coef: 0.01, lmbda: 0.95, scale_mapping: biased_softplus_0.5}
  # A floor of 0.1 under the Gaussian's scale (pre-tanh): softplus(x + bias) + 0.1, still 0.5 at the start.
  scale_floor:
    lr_schedule: constant
    algorithm: {use_tanh_normal: true, entropy_coef: 0.001, lmbda: 0.95, scale_mapping: biased_softplus_0.5_0.1}
  # The same, with issue 19's action distribution: an unbounded Normal (starting scale 0.3, as SB3's log_std_init
  # -1.2) whose samples the task clips into [-1, 1]. Its scale drifted to 4.65 in issue 24's MAPPO run on `small`
  # (without unit_box and normalize_advantage).
  clipped_normal:
    lr_schedule: constant
    algorithm: {use_tanh_normal: false, entropy_coef: 0.003, lmbda: 0.95, scale_mapping: biased_softplus_0.3}
  # Issue 19's shipped settings, for comparison: clipped Normal, raw observations, raw advantages.
  issue19:
    lr_schedule: constant
    unit_box: false
    normalize_advantage: false
    algorithm: {use_tanh_normal: false, entropy_coef: 0.003, lmbda: 0.95, scale_mapping: biased_softplus_0.3}
  # BenchMARL's own defaults (its yaml files): 10 copies, 6000 frames an iteration, 45 epochs of 400-frame
  # minibatches, lr 5e-5, no entropy bonus, TanhNormal actions, the raw reward. Diverges (docs/clients.md).
  defaults:
    n_envs: 10
    n_steps: 600
    lr_schedule: constant
    reward_scale: 1.0
    unit_box: false
    normalize_advantage: false
    experiment: {}
    algorithm: {}
    model: {}
