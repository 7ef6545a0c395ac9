# PPO hyperparameters keyed by scenario (rl-baselines3-zoo style); read by train.py.
# n_envs: game copies B (shared mode trains B·N slots); n_timesteps: SB3 timesteps (slot-steps).
# learning_rate "lin_X": linear decay from X to 0. normalize: VecNormalize arguments (obs and reward).
# agent_ids: shared mode appends each agent's one-hot index to its observation; sort_targets: the order of
# each agent's target blocks (false/index, true/nearest, or assigned: its Hungarian-assigned target first);
# claims: each agent sees how much closer it is to each target than its nearest teammate
# (baselines.training.sb3_vec_env.SlotFeatures). reward: team, or difference (each agent's counterfactual credit,
# baselines.training.sb3_vec_env.PEVecEnv). bc: optional behaviour-cloning warm start (baselines.training.warmstart.BCSpec).
# The shipped recipe is one block, anchored: random, paper, small (rollouts of two 30-step episodes, 2M steps) and
# large (8 copies: the same 128 slots).
# reward, agent_ids, sort_targets and claims apply to the shared mode only, as do the recipe keys below
# (critic: own or state, the centralised critic of baselines.training.mappo; prev_action: each agent's previous
# action in its input; curriculum: baselines.training.curriculum.CurriculumSpec, the smooth-cost schedule).
random: &recipe
  n_envs: 32
  n_timesteps: 8.0e+6
  policy: MlpPolicy
  agent_ids: true
  sort_targets: assigned
  claims: false
  reward: difference
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 180
  batch_size: 3840
  n_epochs: 5
  gamma: 0.995
  gae_lambda: 0.95
  learning_rate: lin_5.0e-4
  clip_range: 0.2
  ent_coef: 0.003
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: {pi: [128, 128], vf: [128, 128]}, activation_fn: tanh, log_std_init: -1.2}
  # The imitation recipes' demonstration counts (demos.py sets of oracle-fast; docs/imitation.md): 150 on
  # random, 125 fitted and 25 held out.
  demos: {episodes: 125, held_out: 25}
paper:
  <<: *recipe
  # 40 demonstrations: 32 fitted, 8 held out (the paper's targets are the same in every episode).
  demos: {episodes: 32, held_out: 8}
small:
  <<: *recipe
  n_steps: 60
  n_timesteps: 2.0e+6
  demos: {episodes: 400, held_out: 50}
# 8 copies of 16 agents: the same 128 slots, rollout and agent-step budget as random's 32 copies of 4.
large:
  <<: *recipe
  n_envs: 8
  # 80 demonstrations (about 30 s of planning each): 72 fitted, 8 held out; each holds 16 agents' tracks. The dev
  # seeds' best J: 844 with 8 fitted, 783 with 32, 764 with 72 (docs/imitation.md).
  demos: {episodes: 72, held_out: 8}

# train.py --recipe NAME: one of these applied over the scenario's block (issue 10's methods).
recipes:
  mappo: {critic: state}
  mappo_curriculum:
    critic: state
    curriculum: {alpha_start: 1.0, alpha_end: 100.0, smooth_fraction: 0.5}
  mappo_memory: {critic: state, prev_action: true}
  # Steeper and shorter: the first quarter of training on the surrogate from α 10, then the hard cost.
  mappo_curriculum_sharp:
    critic: state
    curriculum: {alpha_start: 10.0, alpha_end: 100.0, smooth_fraction: 0.25}

  # Issue 16 and 22: learning from the oracle (baselines.training.imitation, the imitation block's keys:
  # ImitationSpec); the demonstrations come from demos.py (runs/demos/<scenario>/oracle-fast by default) and a
  # scenario block's `demos` mapping says how many of them a task fits and holds out.
  # The student sees no history by default: with its previous action in the input the clone copies itself
  # (issue 22: BC -0.608 with the history, -0.251 without, on small). The _hist variants keep it for the ablation.
  bc_oracle:
    imitation: {method: bc}
  # The history inputs: prev_action (its previous action) and target_acc (the targets' accelerations over
  # the last step); target_acc alone is the remedy that keeps no copy of the student's own action.
  bc_oracle_hist:
    prev_action: true
    target_acc: true
    imitation: {method: bc}
  bc_oracle_acc:
    target_acc: true
    imitation: {method: bc}
  # Issue 38: the teacher that sees what the student sees. oracle-obs plans on the targets' laws read back from two
  # observations (demos.py --teacher oracle-obs), and the student gets the same read-back accelerations
  # (target_acc), so nothing the teacher acts on is hidden from it. Every episode of the set is fitted but the
  # scenario's held-out ones; benchmarks/bench_curve.py varies the count (the learning curve).
  bc_obs:
    target_acc: true
    imitation: {method: bc, demos: "runs/demos/{scenario}/oracle-obs", episodes: all}
  # DAgger with that teacher: oracle-obs re-planning from every state the student visits (every: 1) labels it.
  dagger_obs:
    target_acc: true
    imitation: {method: dagger, demos: "runs/demos/{scenario}/oracle-obs", episodes: all, labeller: oracle-obs,
                labeller_kwargs: {every: 1, stages: 8}, rounds: 6, round_episodes: 16, round_epochs: 10}
  # BC on the set and the DART set (demos.py --noise 0.2, oracle-obs re-planning every 5 steps): the teacher's clean
  # labels on the states its noisy executions reach, fitted whole beside the set.
  bc_obs_dart:
    target_acc: true
    imitation: {method: bc, demos: "runs/demos/{scenario}/oracle-obs", episodes: all,
                extra_demos: ["runs/demos/{scenario}/oracle-obs-dart0.2"]}
  # PPO fine-tuning (kickstart) from the BC student.
  kickstart_obs_bc:
    target_acc: true
    imitation: {method: kickstart, demos: "runs/demos/{scenario}/oracle-obs", episodes: all, start: bc,
                log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 0.5}
  # PPO fine-tuning (kickstart) from the DAgger student.
  kickstart_obs:
    target_acc: true
    imitation: {method: kickstart, demos: "runs/demos/{scenario}/oracle-obs", episodes: all, start: dagger,
                labeller: oracle-obs, labeller_kwargs: {every: 1, stages: 8}, rounds: 6, round_episodes: 16,
                round_epochs: 10, log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 0.5}
  # DAgger: the re-planning oracle (oracle-mpc, every: 1) labels every state the student visits.
  dagger_oracle:
    imitation: {method: dagger, labeller: oracle-mpc, labeller_kwargs: {every: 1, stages: 8}, rounds: 6,
                round_episodes: 16, round_epochs: 10}
  # PPO from the cloned actor and critic, with a decaying imitation term (kickstarting).
  kickstart_oracle:
    imitation: {method: kickstart, start: bc, log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 0.5}
  # The same, the imitation term held over the whole run (the dev-seed comparison of issue 22).
  kickstart_oracle_long:
    imitation: {method: kickstart, start: bc, log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 1.0}
  # Residual students (session 9): the policy outputs a correction to the observation-only greedy action
  # (baselines.policies.pursuit.greedy_actions, the greedy-obs heuristic), appended to its input; an output of
  # 0 plays greedy-obs. Plain PPO over that base, and kickstarting towards the teacher's corrections.
  ppo_residual:
    residual: true
  # The residual on the board's greedy (session 10): the base plays the suite's tuned greedy settings for the task
  # (its lead, hold and hysteresis: the assignment is kept per team from step to step), resolved when the run
  # starts and stored in its args.json; an output of 0 plays greedy-obs with those settings.
  ppo_residual_suite:
    residual: suite
  # The same with a third of the exploration noise (sigma 0.1 instead of 0.3 at the start) and half the learning
  # rate: on the tuned base PPO's corrections mostly made the dev J worse (session 10, dev-seed ablation).
  ppo_residual_suite_quiet:
    residual: suite
    learning_rate: lin_2.5e-4
    policy_kwargs: {net_arch: {pi: [128, 128], vf: [128, 128]}, activation_fn: tanh, log_std_init: -2.3}
  # The same base, each agent paid the team reward instead of its difference reward (session 15, paper's dev seeds:
  # there every ppo_residual_suite run got worse as it trained).
  ppo_residual_suite_team:
    residual: suite
    reward: team
  # The residual on greedy-avoid's rule from the observations alone (session 15: greedy-avoid-obs plays as the
  # board's greedy-avoid, whose laws it rebuilds from two observations), at greedy-avoid's settings (greedy's
  # defaults, hysteresis 0.2 km): an output of 0 plays greedy-avoid-obs.
  ppo_residual_avoid:
    residual: {avoid: true, hysteresis: 0.2}
  # The same with ppo_residual_suite_quiet's exploration (sigma 0.1 at the start, half the learning rate): on the
  # avoid base PPO's corrections made the dev J of random and large worse from the first evaluation on (session 15).
  ppo_residual_avoid_quiet:
    residual: {avoid: true, hysteresis: 0.2}
    learning_rate: lin_2.5e-4
    policy_kwargs: {net_arch: {pi: [128, 128], vf: [128, 128]}, activation_fn: tanh, log_std_init: -2.3}
  kickstart_residual:
    residual: true
    imitation: {method: kickstart, start: bc, log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 0.5}
  # Kickstarting on the tuned base (session 11): the residual of ppo_residual_suite, its clone and imitation term
  # fitted to the teacher's action minus that base.
  kickstart_residual_suite:
    residual: suite
    imitation: {method: kickstart, start: bc, log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 0.5}
  # DAgger on the tuned residual (session 14): the student drives, oracle-mpc re-planning every 40 steps from its
  # states labels them (4 rounds of 16 episodes), then kickstarting from the kept round.
  kickstart_residual_dagger:
    residual: suite
    imitation: {method: kickstart, start: dagger, labeller: oracle-mpc, labeller_kwargs: {every: 40, stages: 2},
                rounds: 4, round_episodes: 16, round_epochs: 10, log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 0.5}
  kickstart_oracle_hist:
    prev_action: true
    target_acc: true
    imitation: {method: kickstart, start: bc, log_std: -2.0, bc_weight: 1.0, bc_decay_fraction: 0.5}
