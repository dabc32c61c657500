"""PPO's networks: the actor-critic (policy, extrinsic and intrinsic value heads, SL's P_psi) and its layers."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from precondrl.core.bn import PreconditionBN
from precondrl.placements.learner import SLLabeler, make_p_head

__all__ = ["ActorCritic", "SLSpec", "layer"]


@dataclass
class SLSpec:
    """Where SL finds phi, sigma: the last ``tail`` entries of the flat observation start with them."""

    bn: PreconditionBN
    tail: int
    labeler: SLLabeler = field(init=False)

    def __post_init__(self) -> None:
        self.labeler = SLLabeler(self.bn)

    @property
    def n_features(self) -> int:
        """Length of phi (the BN's predicate features)."""
        return self.bn.feature_dim



def layer(i: int, o: int, std: float = float(np.sqrt(2))) -> nn.Linear:
    """A Linear layer with orthogonal weights (gain ``std``) and zero bias."""
    lin = nn.Linear(i, o)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.zeros_(lin.bias)
    return lin


class ActorCritic(nn.Module):
    """Shared MLP trunk, a policy head and extrinsic + intrinsic value heads (+ optional P_psi)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int, sl: SLSpec | None = None, sl_shared: bool = False):
        super().__init__()
        self.trunk = nn.Sequential(layer(obs_dim, hidden), nn.ReLU(), layer(hidden, hidden), nn.ReLU())
        self.pi = layer(hidden, n_actions, 0.01)
        self.v_ext = layer(hidden, 1, 1.0)
        self.v_int = layer(hidden, 1, 1.0)
        self.sl = sl
        self.sl_shared = sl_shared
        if sl is not None:
            self.p_head = make_p_head(sl.n_features + (hidden if sl_shared else 0), len(sl.bn.structural))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Policy logits, extrinsic and intrinsic values, and P_psi's logits (None without SL)."""
        h = self.trunk(obs)
        p_logits = None
        if self.sl is not None:
            start = obs.shape[-1] - self.sl.tail
            feats = obs[..., start : start + self.sl.n_features]
            p_logits = self.p_head(torch.cat([feats, h], -1) if self.sl_shared else feats)
        return self.pi(h), self.v_ext(h).squeeze(-1), self.v_int(h).squeeze(-1), p_logits
