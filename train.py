"""Train PPO: ``python train.py --scenario random --total-timesteps N --n-envs B --seed S --out RUN_DIR``."""

from baselines.training.train import main

if __name__ == "__main__":
    main()
