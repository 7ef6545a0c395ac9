# BenchMARL settings keyed by scenario; read by train.py --backend benchmarl (baselines/training/benchmarl.py).
# n_envs: game copies; n_steps: steps of each copy per iteration (an iteration collects n_envs·n_steps
# env-steps, BenchMARL's "frames"); n_timesteps: agent-steps per run (as SB3's shared mode counts them);
# reward_scale: the factor on the team reward the learner sees (J is scored on the env's own cost);
# experiment / algorithm / model: BenchMARL's ExperimentConfig, Mappo/IppoConfig and MlpConfig fields, over
# BenchMARL's own yaml defaults. Why these differ from BenchMARL's defaults: docs/clients.md, "Stable settings".
random: &stable
  n_envs: 16
  n_steps: 180
  n_timesteps: 2.0e+6
  reward_scale: 0.05
  experiment:
    lr: 3.0e-4
    gamma: 0.995
    on_policy_n_minibatch_iters: 5
    on_policy_minibatch_size: 960
    clip_grad_val: 0.5
  algorithm:
    use_tanh_normal: false
    entropy_coef: 0.003
    lmbda: 0.95
    scale_mapping: biased_softplus_0.3
  model:
    num_cells: [128, 128]
paper: *stable
small:
  <<: *stable
  n_steps: 60

# train.py --recipe NAME: one of these over the scenario's block.
recipes:
  # BenchMARL's own defaults (its yaml files): 10 copies, 6000 frames an iteration, 45 epochs of 400-frame
  # minibatches, lr 5e-5, no entropy bonus, TanhNormal actions, the raw reward. Diverges (docs/clients.md).
  defaults:
    n_envs: 10
    n_steps: 600
    reward_scale: 1.0
    experiment: {}
    algorithm: {}
    model: {}
