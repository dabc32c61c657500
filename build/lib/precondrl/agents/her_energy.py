"""Energy-based prioritisation of hindsight experience (EBP; Zhao & Tresp, CoRL 2018).

HER replays every stored episode alike, yet in a manipulation task most early episodes never touch
the object, and their relabelled goals ("leave the cube where it is") teach little. EBP samples an
episode with probability proportional to its **trajectory energy**: the sum over its transitions of
the increase in the object's potential plus kinetic energy (unit mass), each increase clipped to
``[0, clip]``. An episode in which the cube is lifted outweighs one in which it is pushed, and one in
which it never moves is all but never replayed (its energy is the simulator's settling jitter,
~1e-7; if no episode has any energy, sampling is uniform, as in plain HER). Within an episode,
transitions are uniform.

The object is read from the observation's ``achieved_goal`` (its first three entries are a
position in metres, z up), so the prioritisation knows nothing of preconditions or of the BN: it
is a change of the replay, applied to every row of a benchmark alike. (On Fetch's g*-target rows,
``se_targets`` and ``sl_targets``, the achieved goal is the gripper's position, so there the energy
is the gripper's.)

Example:
    >>> from precondrl.agents.her_energy import trajectory_energy
    >>> lift = np.array([[0.0, 0.0, 0.42], [0.0, 0.0, 0.44], [0.0, 0.0, 0.46]])
    >>> round(float(trajectory_energy(lift, dt=0.04, clip=0.5)), 3)
    0.517
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples

GRAVITY = 9.81

__all__ = ["EnergyHerReplayBuffer", "trajectory_energy"]


def trajectory_energy(positions: np.ndarray, *, dt: float, clip: float, w_potential: float = 1.0,
                      w_kinetic: float = 1.0) -> float:
    """EBP's trajectory energy of an object's positions ``(T + 1, >= 3)`` (z is column 2).

    Potential energy is measured from the first position's height; velocity is the finite
    difference over ``dt``. The result is the sum of the clipped per-transition energy increases.
    """
    pos = np.asarray(positions, dtype=np.float64)[:, :3]
    if len(pos) < 2:
        return 0.0
    potential = GRAVITY * (pos[1:, 2] - pos[0, 2])
    kinetic = 0.5 * np.sum((np.diff(pos, axis=0) / dt) ** 2, axis=1)
    total = w_potential * potential + w_kinetic * kinetic
    gain = np.concatenate([total[:1], np.diff(total)])  # the first transition's gain is measured from rest
    return float(np.clip(gain, 0.0, clip).sum())


class EnergyHerReplayBuffer(HerReplayBuffer):
    """SB3's :class:`HerReplayBuffer` that samples episodes in proportion to their trajectory energy.

    Args:
        energy_clip: the cap on one transition's energy increase (EBP's ``clip_energy``; 0.5 for Fetch).
        energy_temperature: episode weights are ``energy ** (1 / (temperature + 0.01))``, as in EBP.
        energy_dt: seconds between two observations (Fetch: 20 substeps x 2 ms = 0.04).
        priority_seed: seed of the generator that draws the minibatch's episodes.
        energy_rank: weigh an episode by the dense rank of its energy among the stored episodes
            (0 for the lowest) instead of by the energy itself: EBP's ``rank_method`` option, a far
            flatter prioritisation (the top episode weighs about twice the average).

    Everything else (relabelling, the ``future`` strategy, rewards) is HER's own.
    """

    energy_rank: bool = False  # the class default keeps buffers pickled before the option loadable

    def __init__(self, *args: Any, energy_clip: float = 0.5, energy_temperature: float = 1.0,
                 energy_dt: float = 0.04, priority_seed: int | None = None, energy_rank: bool = False,
                 **kwargs: Any) -> None:
        if not energy_clip > 0:
            raise ValueError(f"energy_clip must be > 0 (EBP uses 0.5 on Fetch), got {energy_clip!r}")
        if not energy_temperature >= 0:
            raise ValueError(f"energy_temperature must be >= 0 (EBP's default is 1), got {energy_temperature!r}")
        if not energy_dt > 0:
            raise ValueError(f"energy_dt is the time between observations in seconds, > 0; got {energy_dt!r}")
        super().__init__(*args, **kwargs)
        ag = self.observation_space.spaces.get("achieved_goal")  # type: ignore[attr-defined]
        if ag is None or ag.shape is None or len(ag.shape) != 1 or ag.shape[0] < 3:
            raise ValueError("EnergyHerReplayBuffer reads an object position from the first 3 entries of "
                             f"'achieved_goal', but the observation space has {ag!r}; use HerReplayBuffer "
                             "for goals that are not positions")
        self.energy_clip, self.energy_dt = float(energy_clip), float(energy_dt)
        self.energy_temperature, self.energy_rank = float(energy_temperature), bool(energy_rank)
        self.episode_energy = np.zeros((self.buffer_size, self.n_envs), dtype=np.float64)
        self.priority_rng = np.random.default_rng(priority_seed)

    def _compute_episode_length(self, env_idx: int) -> None:
        start = int(self._current_ep_start[env_idx])
        super()._compute_episode_length(env_idx)
        length = int(self.ep_length[start, env_idx])
        idx = np.arange(start, start + length) % self.buffer_size
        ag = self.observations["achieved_goal"]
        positions = np.concatenate([ag[idx[:1], env_idx], self.next_observations["achieved_goal"][idx, env_idx]])
        self.episode_energy[idx, env_idx] = trajectory_energy(positions, dt=self.energy_dt, clip=self.energy_clip)

    def transition_weights(self) -> np.ndarray:
        """Sampling probability of every stored transition, shape ``(rows filled so far, n_envs)``.

        A transition of episode e weighs ``score_e ** (1 / (T + 0.01)) / length_e``, the score being
        the energy (or its dense rank); invalid ones (unfinished or overwritten episodes) weigh 0; all
        scores 0 fall back to uniform.
        """
        n = self.buffer_size if self.full else self.pos  # rows beyond pos were never written
        length = self.ep_length[:n]
        valid = length > 0
        if not np.any(valid):
            raise RuntimeError("Unable to sample before the end of the first episode: choose learning_starts "
                               "greater than the episode length")
        score = np.where(valid, self.episode_energy[:n], 0.0)
        if self.energy_rank:
            score[valid] = np.unique(score[valid], return_inverse=True)[1]
        w = score ** (1.0 / (self.energy_temperature + 0.01)) / np.maximum(length, 1)  # invalid rows: score 0
        total = w.sum()
        return valid / valid.sum() if total <= 0 else w / total

    def sample(self, batch_size: int, env: Any = None) -> DictReplayBufferSamples:  # type: ignore[override]
        """``batch_size`` transitions, real and relabelled as HER splits them, from episodes drawn by energy."""
        # HerReplayBuffer.sample draws its indices uniformly inside the method (no hook); this is the
        # same split into real and relabelled transitions, with the indices drawn by energy.
        import torch as th

        w = self.transition_weights()
        sampled = self.priority_rng.choice(w.size, size=batch_size, replace=True, p=w.ravel())
        batch_idx, env_idx = np.unravel_index(sampled, w.shape)
        n_virtual = int(self.her_ratio * batch_size)
        real = self._get_real_samples(batch_idx[n_virtual:], env_idx[n_virtual:], env)
        virtual = self._get_virtual_samples(batch_idx[:n_virtual], env_idx[:n_virtual], env)
        return DictReplayBufferSamples(
            observations={k: th.cat((real.observations[k], virtual.observations[k])) for k in virtual.observations},
            actions=th.cat((real.actions, virtual.actions)),
            next_observations={k: th.cat((real.next_observations[k], virtual.next_observations[k]))
                               for k in virtual.next_observations},
            dones=th.cat((real.dones, virtual.dones)),
            rewards=th.cat((real.rewards, virtual.rewards)),
        )
