"""Hyper-parameters of PPO + RND (:class:`PPORNDConfig`, saved to the run's ``config.json``)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PPORNDConfig"]


@dataclass
class PPORNDConfig:
    """Hyper-parameters of :class:`~precondrl.agents.ppo_rnd.PPORND` (defaults: the ones used for every ObstructedMaze row).

    An update consumes one rollout of ``n_envs * n_steps`` env steps; a run makes
    ``max(1, total_steps // (n_envs * n_steps))`` updates.
    """

    total_steps: int = 10_000_000
    """Training length in env steps summed over all envs (>= 1; rounded down to whole updates, at least one)."""
    n_envs: int = 16
    """Envs stepped in this process, or in the rollout worker with ``async_rollout`` (>= 1; subprocess envs
    do not pay on 2 cores)."""
    n_steps: int = 128
    """Rollout length per env and update (>= 1)."""
    epochs: int = 8
    """Passes over each rollout per update (>= 1)."""
    minibatches: int = 8
    """Minibatches per epoch (>= 1): each has ``n_envs * n_steps // minibatches`` samples."""
    lr: float = 2.5e-4
    """Adam learning rate (eps 1e-5) of the actor-critic, P_psi and the RND predictor (> 0)."""
    anneal_lr: bool = True
    """Decay the learning rate linearly from ``lr`` towards 0 over the run's updates."""
    gamma: float = 0.99
    """Extrinsic discount, in [0, 1] (MiniGrid's reward already decays with episode length)."""
    int_gamma: float = 0.99
    """Intrinsic discount, in [0, 1]; intrinsic returns are non-episodic (episode ends do not cut them)."""
    gae_lambda: float = 0.95
    """GAE's lambda for both advantages, in [0, 1]."""
    clip: float = 0.2
    """PPO's clip range of the probability ratio (> 0): the ratio is clipped to ``[1 - clip, 1 + clip]``."""
    ent_coef: float = 0.01
    """Weight of the policy entropy bonus in the loss (>= 0)."""
    vf_coef: float = 0.5
    """Weight of the value loss, ``0.5 * MSE`` of the extrinsic head plus, with ``rnd``, the intrinsic one (>= 0)."""
    max_grad_norm: float = 0.5
    """Maximum global gradient norm of an optimiser step (> 0)."""
    ext_coef: float = 2.0
    """Weight of the extrinsic advantage in ``ext_coef * A_E + int_coef * A_I`` (>= 0)."""
    int_coef: float = 1.0
    """Weight of the intrinsic (RND) advantage (>= 0); ignored with ``rnd=False``."""
    rnd: bool = True
    """Random network distillation: a fixed random target net, a trained predictor and their prediction
    error (on normalised observations) as intrinsic reward; False trains on the extrinsic reward alone."""
    rnd_out: int = 64
    """Output (feature) dimension of the RND target and predictor (>= 1)."""
    rnd_hidden: int = 128
    """Hidden width of the RND nets (>= 1; the predictor has one hidden layer more than the target)."""
    update_proportion: float = 0.25
    """Share in [0, 1] of each minibatch the RND predictor trains on (a random subset)."""
    hidden: int = 128
    """Width of the actor-critic's two-layer MLP trunk (>= 1)."""
    masked: bool = False
    """Mask the policy's logits with the env's ``action_masks()``; the masks are stored in the rollout and
    re-applied in the update, so the PPO ratio is taken on the same support."""
    sl_lambda: float = 1.0
    """SL only: weight of P_psi's cross-entropy loss ``sl_lambda * L_P`` in the shared loss (>= 0)."""
    sl_shared: bool = False
    """SL only: P_psi also reads the shared trunk (``L = L_pi + lambda L_P`` through the trunk), not only (phi, sigma)."""
    torch_threads: int = 1
    """torch's thread count in the learner (>= 1)."""
    async_rollout: bool = False
    """Collect the next rollout in a worker process while this one updates (uses a second core): the
    rollout is then one update stale, which PPO's ratio against the stored behaviour log-probs
    absorbs; same seed, same trajectory."""
    checkpoint_every: int = 25
    """Updates between checkpoints (an int >= 1; an update is ``n_envs * n_steps`` env steps; SAC and the GNN
    count env steps instead); the last update always writes one."""
    seed: int = 0
    """Seeds torch (weights), the envs (``seed * 10000`` on) and the minibatch and action draws."""

    def __post_init__(self) -> None:
        """Check the config.

        Raises:
            ValueError: ``checkpoint_every`` is not an int >= 1.
        """
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every counts PPO updates between checkpoints and must be an int >= 1, "
                             f"got {self.checkpoint_every!r}")
