"""Tiny envs and BNs for fast behavioural tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from precondrl import PreconditionBN, Predicate, State, StructuralAction, Subgoal

LEFT, RIGHT, PICKUP, TOGGLE, NOOP = range(5)


class KeyDoorLine(gym.Env[np.ndarray, int]):
    """A corridor 0..7: pick up the key at 2, toggle the door at 5 (needs the key), reach 7.

    obs = [pos / 7, has_key, door_open]; actions: left, right, pickup, toggle, noop.
    Illegal structural actions are silently ignored, as in MiniGrid. Reward 1 at 7 with the door open.
    """

    KEY, DOOR, GOAL = 2, 5, 7

    def __init__(self, max_steps: int = 40) -> None:
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(5)
        self.max_steps = max_steps
        self.received: list[int] = []

    def _obs(self) -> np.ndarray:
        return np.array([self.pos / 7, self.has_key, self.door_open], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.pos, self.has_key, self.door_open, self.t = 0, 0, 0, 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.received.append(int(action))
        self.t += 1
        if action == LEFT:
            self.pos = max(0, self.pos - 1)
        elif action == RIGHT:
            blocked = self.pos == self.DOOR and not self.door_open
            self.pos = min(self.GOAL, self.pos + (0 if blocked else 1))
        elif action == PICKUP and self.pos == self.KEY and not self.has_key:
            self.has_key = 1
        elif action == TOGGLE and self.pos == self.DOOR and self.has_key:
            self.door_open = 1 - self.door_open
        done = self.pos == self.GOAL
        return self._obs(), float(done), done, self.t >= self.max_steps, {}


def key_door_bn(pickup_fire_when: str | None = None, noop_action: int | None = NOOP) -> PreconditionBN:
    return PreconditionBN(
        name="key-door-line",
        n_actions=5,
        states=[State("pos", lambda o: np.rint(o[..., 0] * 7)), State("inv", lambda o: o[..., 1:3])],
        predicates=[
            Predicate("at_key", ("pos",), lambda p: p == KeyDoorLine.KEY),
            Predicate("at_door", ("pos",), lambda p: p == KeyDoorLine.DOOR),
            Predicate("has_key", ("inv",), lambda i: i[..., 0] > 0.5),
            Predicate("door_open", ("inv",), lambda i: i[..., 1] > 0.5),
        ],
        subgoals=[Subgoal("key_held", "has_key", latch=True), Subgoal("door_opened", "door_open", latch=True)],
        structural=[
            StructuralAction("pickup_key", PICKUP, "at_key & ~has_key", serves="key_held", fire_when=pickup_fire_when),
            StructuralAction("toggle_door", TOGGLE, "at_door & has_key & ~door_open", serves="door_opened"),
        ],
        navigation=(LEFT, RIGHT),
        noop_action=noop_action,
        action_names=("left", "right", "pickup", "toggle", "noop"),
    )


class BitsEnv(gym.Env[np.ndarray, int]):
    """Observations are random bit vectors (seeded); records every action it receives."""

    def __init__(self, n_bits: int, n_actions: int, horizon: int = 20) -> None:
        self.observation_space = gym.spaces.MultiBinary(n_bits)
        self.action_space = gym.spaces.Discrete(n_actions)
        self.n_bits, self.horizon = n_bits, horizon
        self.log: list[tuple[np.ndarray, int]] = []  # (obs the action was taken on, action)
        self.episode_starts: list[int] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        self.obs = self.np_random.integers(0, 2, self.n_bits).astype(np.int8)
        self.episode_starts.append(len(self.log))
        return self.obs.copy(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.log.append((self.obs.copy(), int(action)))
        self.t += 1
        self.obs = self.np_random.integers(0, 2, self.n_bits).astype(np.int8)
        return self.obs.copy(), 0.0, False, self.t >= self.horizon, {}


def random_episodes(env: gym.Env, n_actions: int, episodes: int, seed: int = 0, first_seed: int = 0) -> list[float]:
    """Run uniformly random episodes (reset seeds first_seed, first_seed + 1, ...; actions from ``seed``).

    Returns each episode's final reward; the env is left at the last episode's end.
    """
    rng = np.random.default_rng(seed)
    finals = []
    for ep in range(episodes):
        env.reset(seed=first_seed + ep)
        done, r = False, 0.0
        while not done:
            _, r, te, tr, _ = env.step(int(rng.integers(n_actions)))
            done = te or tr
        finals.append(float(r))
    return finals


def assert_replay_legal(bn: PreconditionBN, log: list[tuple[Any, int]], starts: set[int]) -> int:
    """Re-evaluate the BN (own tracker) on each observation an action was taken on; every structural
    action the env received must have been legal. Returns how many structural actions were checked."""
    tracker = bn.new_tracker()
    checked = 0
    for t, (obs, a) in enumerate(log):
        if t in starts:
            tracker.reset()
        ev = bn.evaluate(obs, tracker=tracker)
        if a in bn.structural_ids:
            checked += 1
            assert ev.action_mask[a], f"illegal structural action {a} executed at step {t}: {ev.values()}"
    return checked
