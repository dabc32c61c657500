"""The action log of an off-policy run: its replay buffer rebuilt by replaying the logged actions.

Beside the whole replay buffer (``replay_buffer.pkl``, 60-170 MB at 300k Fetch steps) a checkpoint
keeps the **action log** (``replay_actions.npz``, about 5 MB at 300k steps): the buffer's actions,
the positions where a resume from the pickle reset the env, a digest of the rest and a fingerprint
(every ``FINGERPRINT_STRIDE``-th next observation, float32). The env is deterministic given its
seeds and the actions, so a resume without the pickle rebuilds the buffer by replaying the log
through a fresh env (:func:`replay_action_log`), resetting it (seeded, as a resume does) where the
log says, and goes on from the env state the replay ends in. The replay must match the digest or,
where another CPU changes only the last bits, the fingerprint to ``REPLAY_TOLERANCE`` (else a
:class:`~precondrl.core.errors.CheckpointError`); ``replay_check.json`` records which. The log is
small enough to commit, so a run can go on in a later checkout (``benchmarks/snapshot_run.sh``).
Not for SL: its gripper comes from a head that changes as it learns, so its replay fails the check
(resume it from the pickle).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.agents.runio import atomic_write, checkpoint_error
from precondrl.core.errors import CheckpointError

__all__ = ["ACTION_LOG", "FINGERPRINT_STRIDE", "REPLAY_TOLERANCE", "export_action_log", "logged_resets",
           "replay_action_log", "write_action_log"]

ACTION_LOG = "replay_actions.npz"
REPLAY_TOLERANCE = 1e-5  # how far a replayed observation may be from the logged one: float noise, not drift
FINGERPRINT_STRIDE = 5  # the log keeps every 5th next observation


def _buffer_digest(buf: Any, n: int) -> str:
    """SHA-256 of the first ``n`` stored transitions (observations, next observations, rewards, flags)."""
    h = hashlib.sha256()
    for part in (buf.observations, buf.next_observations):
        for key in sorted(part):
            h.update(np.ascontiguousarray(part[key][:n]).tobytes())
    for arr in (buf.actions, buf.rewards, buf.dones, buf.timeouts):
        h.update(np.ascontiguousarray(arr[:n]).tobytes())
    return h.hexdigest()


def write_action_log(path: Path, buf: Any, n: int, resets: list[int] | tuple[int, ...] = ()) -> None:
    """Write the log of the first ``n`` transitions of ``buf`` to ``path``.

    ``resets``: buffer positions whose transition began at a seeded env reset that was no episode end.

    Beside the digest the log keeps a fingerprint, every ``FINGERPRINT_STRIDE``-th next observation
    (float32): on another CPU a replay can differ in the last bits (the digest then fails) and still
    follow every logged trajectory, which the fingerprint shows.
    """
    with path.open("wb") as fh:
        np.savez_compressed(fh, actions=buf.actions[:n], digest=np.array(_buffer_digest(buf, n)),
                            resets=np.asarray([r for r in resets if r < n], dtype=np.int64),
                            fingerprint=_fingerprint(buf, n))


def _fingerprint(buf: Any, n: int) -> np.ndarray:
    rows = np.unique(np.r_[np.arange(FINGERPRINT_STRIDE - 1, n, FINGERPRINT_STRIDE), max(n - 1, 0)])[:n]
    return np.concatenate([buf.next_observations[k][rows] for k in sorted(buf.next_observations)],
                          axis=-1).astype(np.float32)


def logged_resets(path: Path, pos: int) -> list[int]:
    """The reset positions an action log holds, before buffer position ``pos`` (none in older logs)."""
    if not path.exists():
        return []
    try:
        with np.load(path) as data:
            return [int(r) for r in data["resets"] if r < pos] if "resets" in data else []
    except Exception:  # noqa: BLE001 (a corrupt log only matters to a replay, which reports it)
        return []


def export_action_log(run_dir: str | Path) -> Path:
    """Write a run's action log from its ``replay_buffer.pkl`` (for checkpoints saved before logs existed).

    The pickle does not say where earlier resumes reset the env: the log assumes none did.

    Example:
        >>> export_action_log("runs/deep-utd2-ln/fetch-pick-place/baseline-s1")  # doctest: +SKIP
    """
    from stable_baselines3.common.save_util import load_from_pkl

    pkl = Path(run_dir) / "replay_buffer.pkl"
    if not pkl.exists():
        raise CheckpointError(f"{str(pkl)!r} does not exist: export_action_log reads a run's replay buffer")
    buf = load_from_pkl(pkl)
    if buf.full:
        raise CheckpointError(f"the replay buffer in {str(pkl)!r} is full: a finished run has nothing to resume, "
                              "and one whose buffer wrapped around cannot be replayed")
    out = pkl.with_name(ACTION_LOG)
    atomic_write(out, lambda tmp: write_action_log(tmp, buf, int(buf.pos)))
    return out



def replay_action_log(model: Any, venv: Any, path: Path, run: Path | None = None) -> list[int]:
    """Refill ``model``'s fresh replay buffer by stepping ``venv`` (fresh, seeded) through the logged actions.

    Args:
        model: an SB3-API off-policy algorithm whose buffer is empty.
        venv: the vector env it trains on.
        path: the action log.
        run: the run directory, where ``replay_check.json`` records what the resume rests on.

    Returns:
        The buffer positions where the logged run reset the env (for the next log).

    Raises:
        CheckpointError: the log cannot be read, holds actions of another shape, or its replay does
            not reproduce the recorded transitions.
    """
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    try:
        with np.load(path) as data:
            actions, digest = data["actions"], str(data["digest"])
            resets = {int(r) for r in data["resets"]} if "resets" in data else set()
            fingerprint = data["fingerprint"] if "fingerprint" in data else None
    except Exception as e:  # noqa: BLE001
        raise checkpoint_error(path, e, "action log") from e
    want = (venv.num_envs, *model.action_space.shape)
    if actions.shape[1:] != want:
        raise CheckpointError(f"action log {str(path)!r} holds actions of shape {actions.shape[1:]}, this run's "
                              f"policy acts with {want}: resume with the config the run was trained with")
    model._last_obs = venv.reset()  # noqa: SLF001 (SB3's own rollout state), seeded as at the run's start
    for i, a in enumerate(actions):
        if i in resets:  # what a resume from the pickle did here: cut the episode, reset with the run's seed
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # SB3 warns that it truncates the episode
                model.replay_buffer.truncate_last_trajectory()
            venv.seed(model.seed)
            model._last_obs = venv.reset()  # noqa: SLF001
        new_obs, rewards, dones, infos = venv.step(model.policy.unscale_action(a))
        # SB3's own store (the mixins' hooks would re-derive what the log already holds as executed)
        OffPolicyAlgorithm._store_transition(model, model.replay_buffer, a, new_obs, rewards, dones, infos)  # noqa: SLF001
    exact = _buffer_digest(model.replay_buffer, len(actions)) == digest
    drift = None if fingerprint is None else float(np.abs(
        _fingerprint(model.replay_buffer, len(actions)) - fingerprint).max(initial=0.0))
    if not exact and (drift is None or drift > REPLAY_TOLERANCE):
        raise CheckpointError(f"replaying {str(path)!r} did not reproduce the recorded transitions ("
                              + ("a log without a fingerprint" if drift is None else
                                 f"observations up to {drift:.3g} off, more than {REPLAY_TOLERANCE:g}")
                              + "; another MuJoCo or gymnasium-robotics build, another env config, or a log "
                              "written before logs recorded where resumes reset the env?): resume from "
                              "replay_buffer.pkl instead")
    if run is not None:  # what a resume from this log rests on
        (run / "replay_check.json").write_text(json.dumps(
            {"transitions": len(actions), "resets": sorted(resets), "digest_equal": exact,
             "max_observation_drift": drift}))
    # a checkpoint is taken inside a step, before it is stored: that step is redone
    model.num_timesteps = max(len(actions) * venv.num_envs, model.num_timesteps - venv.num_envs)
    return sorted(resets)

