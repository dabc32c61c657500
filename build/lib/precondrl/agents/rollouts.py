"""PPO's rollout storage and collection: the time-major buffers, the sync and async collectors, GAE, the episode log.

:class:`SyncRollouts` collects each rollout with the current net, then the update runs;
:class:`AsyncRollouts` collects rollout k+1 in a worker process while the learner updates on
rollout k (two shared-memory buffers alternate; the worker acts with the parameters published
before its rollout started). Both snapshot what a resume needs to go on with the next rollout.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from precondrl.agents.action_sampling import masked_logits
from precondrl.agents.ppo_nets import ActorCritic
from precondrl.agents.runio import dump_state, load_state
from precondrl.core.trace import EVENT_KINDS

if TYPE_CHECKING:
    from precondrl.agents.ppo_rnd import PPORND

__all__ = ["AsyncRollouts", "Collector", "EpisodeLog", "Rollout", "SyncRollouts", "gae"]


@dataclass
class Rollout:
    """One rollout's arrays, time-major ``(T, n, ...)``; ``last_v*``: the behaviour net's values after it."""

    obs: np.ndarray
    next_obs: np.ndarray
    act: np.ndarray
    logp: np.ndarray
    rew: np.ndarray
    done: np.ndarray
    vext: np.ndarray
    vint: np.ndarray
    mask: np.ndarray
    label: np.ndarray
    last_vext: np.ndarray
    last_vint: np.ndarray

    @classmethod
    def zeros(cls, T: int, n: int, obs_dim: int, n_policy: int, shared: bool = False) -> Rollout:
        """Zero-filled buffers (``shared``: in shared memory, for a worker process); masks all True."""
        def z(shape: tuple[int, ...], dtype: torch.dtype) -> np.ndarray:
            t = torch.zeros(shape, dtype=dtype)
            return (t.share_memory_() if shared else t).numpy()  # shared: a worker process writes it in place

        f, i = torch.float32, torch.int64
        out = cls(z((T, n, obs_dim), f), z((T, n, obs_dim), f), z((T, n), i), z((T, n), f), z((T, n), f),
                  z((T, n), f), z((T, n), f), z((T, n), f), z((T, n, n_policy), torch.bool), z((T, n), i),
                  z((n,), f), z((n,), f))
        out.mask[:] = True
        return out


class Collector:
    """Steps ``n_envs`` envs for one rollout with ``net`` (the behaviour policy) into a :class:`Rollout`."""

    def __init__(self, agent: PPORND, net: ActorCritic, env_seed: int, rng: np.random.Generator,
                 saved: bytes | None = None) -> None:
        self.cfg, self.sl, self.net, self.rng = agent.cfg, agent.sl, net, rng
        restored = load_state(saved, "the training envs")
        if restored is not None and len(restored["envs"]) == agent.cfg.n_envs:  # the envs as they were, mid-episode
            self.envs: list[gym.Env[Any, Any]] = restored["envs"]
            self.obs: np.ndarray = restored["obs"]
        else:
            self.envs = [agent.make_env() for _ in range(agent.cfg.n_envs)]
            self.obs = np.stack([e.reset(seed=env_seed + i)[0] for i, e in enumerate(self.envs)]).astype(np.float32)
        if self.sl is not None:
            self.struct_ids = np.array([sa.action for sa in self.sl.bn.structural])
            self.nav_ids = np.asarray(self.sl.bn.navigation)

    @torch.no_grad()
    def collect(self, buf: Rollout) -> list[tuple[float, dict[str, int]]]:
        """Fill ``buf``; returns (final reward, trace counts) of each episode that ended in it."""
        cfg, envs, obs, n = self.cfg, self.envs, self.obs, self.cfg.n_envs
        finished: list[tuple[float, dict[str, int]]] = []
        for t in range(cfg.n_steps):
            buf.obs[t] = obs
            if cfg.masked:
                buf.mask[t] = np.stack([e.get_wrapper_attr("action_masks")() for e in envs])
            if self.sl is not None:
                buf.label[t] = [self.sl.labeler(e.get_wrapper_attr("evaluation")) for e in envs]
            logits, ve, vi, p_logits = self.net(torch.from_numpy(obs))
            if cfg.masked:
                logits = masked_logits(logits, torch.from_numpy(buf.mask[t]))
            dist = torch.distributions.Categorical(logits=logits, validate_args=False)
            a = dist.sample()
            buf.logp[t] = dist.log_prob(a).numpy()
            buf.act[t], buf.vext[t], buf.vint[t] = a.numpy(), ve.numpy(), vi.numpy()
            executed = buf.act[t]
            if self.sl is not None:  # P_psi picks a structural action or "none" (then the nav action runs)
                p = torch.softmax(p_logits, -1).numpy()  # type: ignore[union-attr]
                s = (p.cumsum(-1) > self.rng.random((n, 1))).argmax(-1)
                executed = np.where(s > 0, self.struct_ids[np.maximum(s - 1, 0)], self.nav_ids[buf.act[t]])
            for i, e in enumerate(envs):
                o, r, term, trunc, info = e.step(int(executed[i]))
                buf.rew[t, i] = r
                buf.next_obs[t, i] = o
                buf.done[t, i] = float(term or trunc)
                if term or trunc:
                    finished.append((float(r), dict(info.get("precond", {}).get("episode", {}))))
                    o, _ = e.reset()
                obs[i] = o
        _, ve_last, vi_last, _ = self.net(torch.from_numpy(obs))
        buf.last_vext[:], buf.last_vint[:] = ve_last.numpy(), vi_last.numpy()
        return finished

    def dump(self) -> bytes | None:
        """The envs mid-episode and their current observations, for a checkpoint."""
        return dump_state({"envs": self.envs, "obs": self.obs}, "the training envs")

    def close(self) -> None:
        """Close the envs."""
        for e in self.envs:
            e.close()


class SyncRollouts:
    """The plain PPO schedule: each rollout is collected with the current net, then the update runs."""

    def __init__(self, agent: PPORND, env_seed: int, rng: np.random.Generator,
                 state: dict[str, Any] | None = None) -> None:
        self.collector = Collector(agent, agent.net, env_seed, rng, state["envs"] if state else None)
        cfg = agent.cfg
        self.buf = Rollout.zeros(cfg.n_steps, cfg.n_envs, agent.obs_dim, agent.n_policy)

    def next(self, more: bool) -> tuple[Rollout, list[tuple[float, dict[str, int]]]]:
        """The next rollout and its finished episodes (``more``: another one follows)."""
        return self.buf, self.collector.collect(self.buf)

    def snapshot(self) -> dict[str, Any]:
        """What a resume needs to go on with the next rollout (the update RNG is saved beside)."""
        return {"envs": self.collector.dump()}

    def close(self) -> None:
        """Close the envs."""
        self.collector.close()


class AsyncRollouts:
    """Rollout k+1 is collected in a worker process while the learner updates on rollout k.

    The worker has its own envs and a shared-memory copy of the net: two rollout buffers
    alternate, the worker acts with the parameters published before its rollout started (one
    update behind the learner).

    A checkpoint taken after update k must let a resume go on with rollout k+1, which the worker is
    already collecting: so the worker sends its state (envs, RNGs) at the end of each rollout whose
    update ``checkpoint_due``, and :meth:`snapshot` adds the parameters rollout k+1 runs with.
    """

    def __init__(self, agent: PPORND, env_seed: int, rng: np.random.Generator,
                 checkpoint_due: Callable[[int], bool] = lambda u: False, state: dict[str, Any] | None = None) -> None:
        import copy
        import multiprocessing as mp

        self.agent = agent
        cfg = agent.cfg
        self.shared_net = copy.deepcopy(agent.net)
        if state is not None and state.get("behaviour_net") is not None:  # a resume: the net rollout k+1 runs with
            self.shared_net.load_state_dict(state["behaviour_net"])
        self.shared_net.share_memory()
        self.bufs = [Rollout.zeros(cfg.n_steps, cfg.n_envs, agent.obs_dim, agent.n_policy, shared=True)
                     for _ in range(2)]
        self.due = checkpoint_due
        self.worker_state: dict[str, Any] | None = None  # the worker's, at the end of the last rollout received
        ctx = mp.get_context("fork")  # the env factory is a closure: inherit it, never pickle it
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_rollout_worker, daemon=True,
                                args=(agent, self.shared_net, self.bufs, env_seed, rng, child,
                                      state.get("worker") if state else None))
        self.proc.start()
        child.close()
        self.rollout = agent.update_idx  # index of the rollout the worker collects
        self.conn.send(("collect", 0, self.due(self.rollout + 1)))

    def _publish(self) -> None:
        with torch.no_grad():
            for dst, src in zip(self.shared_net.parameters(), self.agent.net.parameters(), strict=True):
                dst.copy_(src)

    def next(self, more: bool) -> tuple[Rollout, list[tuple[float, dict[str, int]]]]:
        """The rollout the worker finished and its episodes; ``more`` starts the next one first."""
        msg = self.conn.recv()
        if msg[0] == "error":
            raise RuntimeError(f"the rollout worker failed:\n{msg[1]}")
        slot, finished, self.worker_state = msg[1], msg[2], msg[3]
        if more:  # start the next rollout before this one's update: that is the overlap
            self._publish()
            self.rollout += 1
            self.conn.send(("collect", 1 - slot, self.due(self.rollout + 1)))
        return self.bufs[slot], finished

    def snapshot(self) -> dict[str, Any]:
        """The worker's state after the rollout just received and the parameters of the one it collects now."""
        net = {k: v.detach().clone() for k, v in self.shared_net.state_dict().items()}
        return {"worker": self.worker_state, "behaviour_net": net}

    def close(self) -> None:
        """Stop the worker (terminated if it does not end within 10 s) and close the pipe."""
        if self.proc.is_alive():
            try:
                self.conn.send(("close", None, False))
            except OSError:  # the worker is already gone
                pass
            self.proc.join(timeout=10)
            if self.proc.is_alive():
                self.proc.terminate()
        self.conn.close()


def _rollout_worker(agent: PPORND, net: ActorCritic, bufs: list[Rollout], env_seed: int,
                    rng: np.random.Generator, conn: Any, state: dict[str, Any] | None = None) -> None:
    import traceback

    torch.set_num_threads(1)
    collector = None
    try:
        saved = None
        if state is not None:  # a resume: the worker's RNGs and envs as they were after its last rollout
            rng.bit_generator.state = state["rng"]
            torch.set_rng_state(torch.from_numpy(np.array(state["torch_rng"], dtype=np.uint8)))
            saved = state["envs"]
        collector = Collector(agent, net, env_seed, rng, saved)
        while True:
            cmd, slot, snapshot = conn.recv()
            if cmd == "close":
                break
            finished = collector.collect(bufs[slot])
            mine = None
            if snapshot:  # the learner checkpoints after this rollout's update
                mine = {"envs": collector.dump(), "rng": rng.bit_generator.state,
                        "torch_rng": torch.get_rng_state().numpy().copy()}
            conn.send(("done", slot, finished, mine))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):  # the learner is gone (killed, or closed its end)
        pass
    except Exception:  # noqa: BLE001  (report to the learner, which raises)
        try:
            conn.send(("error", traceback.format_exc()))
        except OSError:
            pass
    finally:
        if collector is not None:
            collector.close()


def gae(rew: np.ndarray, val: np.ndarray, last_val: np.ndarray, done: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """GAE where ``done[t]`` marks that the episode ended after step t (the env was reset)."""
    T = rew.shape[0]
    adv = np.zeros_like(rew)
    last = np.zeros_like(last_val)
    for t in reversed(range(T)):
        nv = last_val if t == T - 1 else val[t + 1]
        nonterm = 1.0 - done[t]
        delta = rew[t] + gamma * nv * nonterm - val[t]
        last = delta + gamma * lam * nonterm * last
        adv[t] = last
    return adv



class EpisodeLog:
    """Counts finished episodes from the (immediately reset) envs; success = positive final reward."""

    def __init__(self) -> None:
        self.n = 0
        self.recent: deque[tuple[float, float, dict[str, int]]] = deque(maxlen=100)

    def state(self) -> dict[str, Any]:
        """The count and recent episodes (for a checkpoint)."""
        return {"n": self.n, "recent": list(self.recent)}

    def load(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state`."""
        self.n = int(state["n"])
        self.recent.clear()
        self.recent.extend(tuple(r) for r in state["recent"])  # type: ignore[misc]

    def add(self, final_reward: float, counts: dict[str, int]) -> None:
        """Count one finished episode (success: ``final_reward > 0``) and its trace counts."""
        self.n += 1
        self.recent.append((float(final_reward > 0), float(final_reward), counts))

    def summary(self) -> dict[str, Any]:
        """Episodes so far and the recent ones' success, return and trace counts per episode."""
        if not self.recent:
            return {"episodes": self.n, "success_recent": float("nan"), "return_recent": float("nan")}
        out: dict[str, Any] = {
            "episodes": self.n,
            "success_recent": float(np.mean([s for s, _, _ in self.recent])),
            "return_recent": float(np.mean([r for _, r, _ in self.recent])),
        }
        for k in EVENT_KINDS:
            out[f"per_episode_{k}"] = float(np.mean([c.get(k, 0) for _, _, c in self.recent]))
        return out
