"""Random network distillation (Burda et al. 2019): the nets, the running statistics and the reward filter.

* a fixed random target net and a trained predictor, one layer deeper (:func:`rnd_net`); the
  intrinsic reward is the predictor's error on the normalised next observation
  (:func:`intrinsic_reward`);
* observation normalisation by running mean/std (:class:`RunningMeanStd`), clipped to [-5, 5];
* intrinsic rewards divided by the running std of the *discounted intrinsic return*
  (:func:`discounted_forward`, carried across updates and non-episodic).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from precondrl.agents.ppo_nets import layer

__all__ = ["RunningMeanStd", "discounted_forward", "intrinsic_reward", "rnd_net"]


class RunningMeanStd:
    """Parallel-variance running statistics (numpy)."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        """Fold a batch ``x`` (rows are samples) into the statistics."""
        bm, bv, bc = x.mean(0), x.var(0), x.shape[0]
        delta, tot = bm - self.mean, self.count + bc
        self.mean = self.mean + delta * bc / tot
        self.var = (self.var * self.count + bv * bc + delta**2 * self.count * bc / tot) / tot
        self.count = tot

    def state(self) -> dict[str, Any]:
        """Mean, variance and count (for a checkpoint)."""
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load(self, s: dict[str, Any]) -> None:
        """Restore :meth:`state`."""
        self.mean, self.var, self.count = np.asarray(s["mean"]), np.asarray(s["var"]), float(s["count"])


def rnd_net(obs_dim: int, hidden: int, out: int, deep: bool) -> nn.Sequential:
    """An RND net ``obs_dim -> hidden -> out`` (LeakyReLU; ``deep``: one hidden layer more, the predictor)."""
    layers: list[nn.Module] = [layer(obs_dim, hidden), nn.LeakyReLU()]
    if deep:  # the predictor is one layer deeper than the fixed target, as in Burda et al.
        layers += [layer(hidden, hidden), nn.LeakyReLU()]
    layers.append(layer(hidden, out, 1.0))
    return nn.Sequential(*layers)


def intrinsic_reward(target: nn.Module, pred: nn.Module, obs_rms: RunningMeanStd,
                     next_obs: np.ndarray) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
    """Intrinsic rewards of ``next_obs`` (N, obs_dim), plus the normalised RND input and the (fixed) target features."""
    x = torch.as_tensor(((next_obs - obs_rms.mean) / np.sqrt(obs_rms.var + 1e-8)).clip(-5, 5), dtype=torch.float32)
    with torch.no_grad():
        feats = target(x)
        r = ((feats - pred(x)) ** 2).sum(-1).div(2).numpy()
    return r, x, feats


def discounted_forward(int_r: np.ndarray, gamma: float, state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """RND's reward filter: running discounted intrinsic return per env, carried across updates."""
    if state is None or state.shape != int_r.shape[1:]:
        state = np.zeros(int_r.shape[1:])
    out = np.zeros_like(int_r)
    for t in range(int_r.shape[0]):
        state = state * gamma + int_r[t]
        out[t] = state
    return out, state

