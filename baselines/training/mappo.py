"""A centralised critic for SB3's PPO (MAPPO-style): the actor reads the agent's own input, the critic the global state.

Each slot's input is ``[own features (D_a), global state (S)]`` (``PEVecEnv(critic_state=True)``). The
actor network reads the first ``actor_dim`` entries only, so a trained policy acts on the agent's own
observation (the leaderboard's ``learned`` track); the value network reads the whole vector, the
agent-specific global state of Yu et al., "The Surprising Effectiveness of PPO in Cooperative
Multi-Agent Games" (2022): ``env.state()`` plus the agent's own features, so that per-agent
(difference) rewards get per-agent values.
"""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

__all__ = ["CentralCriticPolicy", "SplitMlpExtractor"]


class SplitMlpExtractor(nn.Module):
    """SB3's ``MlpExtractor`` with the actor on a prefix of the input and the critic on all of it.

    Args:
        feature_dim: width of the whole input (D_a + S).
        actor_dim: D_a, the actor's prefix.
        net_arch: {"pi": [...], "vf": [...]} hidden sizes.
        activation_fn: activation class.
    """

    def __init__(self, feature_dim: int, actor_dim: int, net_arch: dict[str, list[int]],
                 activation_fn: type[nn.Module]) -> None:
        super().__init__()
        if not 1 <= actor_dim < feature_dim:
            raise ValueError(f"actor_dim={actor_dim} is invalid; accepted: an integer in [1, {feature_dim - 1}]")
        self.actor_dim = actor_dim
        pi, vf = list(net_arch.get("pi", [])), list(net_arch.get("vf", []))
        # SB3's own layer builder (output_dim 0: hidden layers only), as its MlpExtractor builds them.
        self.policy_net = nn.Sequential(*create_mlp(actor_dim, 0, pi, activation_fn))
        self.value_net = nn.Sequential(*create_mlp(feature_dim, 0, vf, activation_fn))
        self.latent_dim_pi = pi[-1] if pi else actor_dim
        self.latent_dim_vf = vf[-1] if vf else feature_dim

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(latent_pi, latent_vf) of (batch, D_a + S) features."""
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        """The actor's latent from the own-features prefix only."""
        return self.policy_net(features[..., :self.actor_dim])

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        """The critic's latent from own features and global state."""
        return self.value_net(features)


class CentralCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose actor sees ``obs[..., :actor_dim]`` and whose critic sees all of ``obs``.

    Args:
        actor_dim: D_a, the width of the agent's own features at the start of each input.
        *args, **kwargs: as ``ActorCriticPolicy``; ``net_arch`` must be a {"pi", "vf"} dict (no
            shared layers, which would let the actor read the state).
    """

    def __init__(self, *args: Any, actor_dim: int, **kwargs: Any) -> None:
        self.actor_dim = int(actor_dim)
        net_arch = kwargs.get("net_arch")
        if net_arch is not None and not isinstance(net_arch, dict):
            raise ValueError(f"net_arch={net_arch!r} is invalid for a centralised critic; accepted: a dict "
                             "{'pi': [...], 'vf': [...]} (shared layers would let the actor read the state)")
        kwargs.setdefault("share_features_extractor", True)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = SplitMlpExtractor(self.features_dim, self.actor_dim, self.net_arch, self.activation_fn)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "actor_dim": self.actor_dim}
