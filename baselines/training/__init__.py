"""Training: the SB3 bridge over the batched env, the PPO trainer behind ``train.py``, warm starts."""
