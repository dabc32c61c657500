"""MiniGrid ObstructedMaze-1Dlh: spec card, precondition BN and env factory.

## Description
Two rooms separated by a wall with one locked, colour-matched door. The door's key is hidden
inside a grey box in the agent's room; the blue ball to pick up lies in the other room. The task
order is fixed: toggle the box (reveals the key) -> pick up the key -> toggle the locked door ->
drop the key (hands must be free) -> pick up the blue ball. Env id
``MiniGrid-ObstructedMaze-1Dlh-v0`` from the ``minigrid`` package (3.2.x).

## Action space (minigrid ``Actions``)
| id | name    | BN role                                              |
|----|---------|------------------------------------------------------|
| 0  | left    | navigation                                           |
| 1  | right   | navigation                                           |
| 2  | forward | navigation                                           |
| 3  | pickup  | structural: ``pickup_key``, ``pickup_ball``          |
| 4  | drop    | structural: ``drop_key``                             |
| 5  | toggle  | structural: ``toggle_box``, ``toggle_door``          |
| 6  | done    | inert (a no-op in this env; SV's replacement for a blocked action) |

## Observation and grounding
The BN reads only what the agent perceives: the 7x7x3 egocentric ``image`` (object type, colour,
state per cell; the agent sits at column 3, row 6 and faces row 5). MiniGrid writes the carried
object into the agent's own cell, so "carried" is perceived too. No hidden env state is read.

States:
* ``front``: encoding (type, colour, state) of the cell in front, ``image[3, 5]``.
* ``carried``: encoding of the agent's own cell ``image[3, 6]`` = the carried object (``empty`` if none).
* ``front_ring``: object types of the 3x3 block ``image[2:5, 4:7]`` centred on the front cell: its
  8 neighbours (the cell beyond it is ``[3, 4]``, its sides ``[2, 5]`` and ``[4, 5]``, the agent's
  own cell ``[3, 6]`` and the agent's sides ``[2, 6]`` and ``[4, 6]``).
* ``sides``: type and colour of the agent's side cells ``image[2, 6]`` and ``image[4, 6]``.
* ``ball_route``: the blue ball is in view and a path of seen floor and open-door cells leads
  from the agent's cell to a cell beside the ball without entering the front cell (BFS on the
  7x7 view; unseen cells count as blocked, so a route is a real one). False unless the agent
  carries something and the front cell is empty (nothing to drop, or nowhere).

Predicates (the paper's 9, and ``ball_beside``):
* ``front_is_box``: the front cell holds a box.
* ``front_is_key``: the front cell holds a key.
* ``front_is_locked_door`` / ``front_is_open_door``: a door in state locked / open in front.
* ``front_is_ball``: the blue (target) ball is in front.
* ``front_droppable``: the front cell is empty and a key dropped there cannot cut the agent off
  what it still needs. Either (a) the front cell is "simple" (digital topology): its passable
  4-neighbours (empty floor, doors, the ball, the agent's own cell) form a single run around its
  8 neighbours, so every path through it can go around it and the drop disconnects nothing
  (beside a wall or in a corner is fine; in front of a doorway, in a corridor or while standing
  in the doorway is not); or (b) ``ball_route``: the blue ball is in view and reachable without
  the front cell, so the key may block a passage the task no longer needs (e.g. the doorway
  behind the agent once it stands in the ball's room). ``drop_rule="local"`` keeps (a) only (the
  rule of the commits before 1e5bccf).
* ``carrying_key``, ``carrying_ball``, ``hands_empty``: what the agent carries.
* ``ball_beside`` (a 10th predicate, beyond the paper's 9, read only by SV, through ``drop_key``'s ``fire_when``):
  the blue ball is in one of the agent's side cells (``image[2, 6]``, ``image[4, 6]``), so after a
  drop in front one turn faces it.

Subgoals (ordered; latched for the episode because they leave the 7x7 view):
1. ``box_opened`` = ``front_is_key | carrying_key`` (the key is visible only once the box is opened)
2. ``key_held`` = ``carrying_key``
3. ``door_opened`` = ``front_is_open_door`` (the only door starts locked)
4. ``key_dropped`` = ``door_opened & hands_empty``
5. ``ball_held`` = ``carrying_ball`` (not latched; the episode ends when it holds)

Structural actions and their rules rho_a:
* ``toggle_box`` (toggle) = ``front_is_box & ~box_opened``
* ``pickup_key`` (pickup) = ``front_is_key & hands_empty & ~door_opened`` (never again once the door is open)
* ``toggle_door`` (toggle) = ``front_is_locked_door & carrying_key`` (an open door is never closed)
* ``drop_key`` (drop) = ``carrying_key & door_opened & front_droppable``; SV auto-fires it for a
  policy that did not propose it only when also ``ball_beside`` (``fire_when``). A legal drop the
  policy proposes always passes; the verifier just does not drop the key for a BN-unaware policy
  wherever it may, which strands it (it wants the key back, forbidden once the door is open). SE
  fires it wherever it is legal: with the ball right behind the doorway, no cell puts the ball
  beside the agent with the front cell free, so SE must drop the key before the doorway.
* ``pickup_ball`` (pickup) = ``front_is_ball & hands_empty & door_opened``

Each action serves the subgoal of the same stage, so at most one is consistent with g*.

Declared effects (what holds right after the action ran where its rule held; ``precondrl check-bn``
runs the real env to test them, ``benchmarks/check_bn/minigrid-om-1dlh.txt``): ``toggle_box`` ->
``front_is_key`` (the box turns into its key), ``pickup_key`` -> ``carrying_key``, ``toggle_door`` ->
``front_is_open_door``, ``drop_key`` -> ``hands_empty & front_is_key``, ``pickup_ball`` ->
``carrying_ball``. :class:`ScriptedSolver` solves the task on the real grid (breadth-first search
over poses) for those checks.

## Rewards and termination
Success (pick up the blue ball) gives ``1 - 0.9 * t / max_steps`` and ends the episode; otherwise
0 and truncation at ``max_steps``. The paper normalises with t_max = 576 (minigrid's default for
this env is 288): :func:`make_env` defaults to ``max_steps=576`` and records the value used.
"""

from __future__ import annotations

import struct
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from precondrl.core.bn import PreconditionBN, Predicate, State, StructuralAction, Subgoal

__all__ = ["ACTION_NAMES", "DEFAULT_MAX_STEPS", "ENV_ID", "DropAutofire", "DropRule", "FlatObservation", "ScriptedSolver",
           "ball_route", "make_bn", "make_env"]

ENV_ID = "MiniGrid-ObstructedMaze-1Dlh-v0"
DEFAULT_MAX_STEPS = 576
ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle", "done")

# minigrid.core.constants, repeated so that the BN itself does not import minigrid
UNSEEN, EMPTY, WALL, DOOR, KEY, BALL, BOX = 0, 1, 2, 4, 5, 6, 7
OPEN, LOCKED = 0, 2
BLUE = 2  # COLOR_TO_IDX["blue"]; the ball to find is COLOR_NAMES[0] == "blue"
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = 0, 1, 2, 3, 4, 5, 6


# The front cell's 8 neighbours in cyclic order, as indices into the flattened 3x3 block
# image[2:5, 4:7] (index 3x + y; the front cell is 4, the agent's own cell 5). Consecutive cells
# of the cycle are 4-adjacent; odd positions are the front cell's 4-neighbours.
_CYCLE = np.array([0, 3, 6, 7, 8, 5, 2, 1])
_CORNERS = np.array([0, 2, 4, 6])


def _simple(p: np.ndarray) -> np.ndarray:
    """Whether passable 8-cycles ``p`` (..., 8) make the front cell "simple".

    Simple: its passable 4-neighbours form one run around the cycle, so every path through it can
    go around it.
    """
    prev, nxt = np.roll(p, 1, axis=-1), np.roll(p, -1, axis=-1)
    runs = (p & ~prev).sum(axis=-1)
    runs = np.where(p.all(axis=-1), 1, runs)
    lone_corners = (p & ~prev & ~nxt)[..., _CORNERS].sum(axis=-1)
    result: np.ndarray = runs - lone_corners == 1
    return result


# every 8-cycle pattern, bit k = cycle cell k passable -> simple
_SIMPLE = _simple((np.arange(256)[:, None] >> np.arange(8)) & 1 == 1)
_WEIGHTS = 1 << np.arange(8)


def _droppable(front: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Front cell empty, and a key on it would leave the passable cells around it connected.

    Passable: empty floor, a door or the ball (the target must stay reachable); the agent's own
    cell is passable (it shows the carried object). The front cell is a "simple" cell when its
    passable 4-neighbours form one run around its 8-cycle: then every path through it can go
    around it, so the drop disconnects nothing (a lookup in the 256 cycle patterns).
    """
    t = ring.reshape(*ring.shape[:-2], 9)
    passable = (t == EMPTY) | (t == DOOR) | (t == BALL)
    passable[..., 5] = True
    result: np.ndarray = (front[..., 0] == EMPTY) & _SIMPLE[passable[..., _CYCLE] @ _WEIGHTS]
    return result


# A view as a 49-bit board, bit 7x + y for image[x, y]: y +- 1 is a shift by 1, x +- 1 by 7.
# Python ints for one view (the hot path), uint64 arrays for a batch: the same flood fill.
_FULL = (1 << 49) - 1
_NOT_Y6 = sum(1 << (7 * x + y) for x in range(7) for y in range(6))
_NOT_Y0 = sum(1 << (7 * x + y) for x in range(7) for y in range(1, 7))
_AGENT, _FRONT = 1 << (7 * 3 + 6), 1 << (7 * 3 + 5)


def _bits(mask: np.ndarray) -> Any:
    """(..., 7, 7) booleans -> 49-bit boards: an int for one view, a uint64 array for a batch."""
    packed = np.packbits(mask.reshape(*mask.shape[:-2], 49), axis=-1, bitorder="little")
    if mask.ndim == 2:
        return int.from_bytes(packed.tobytes(), "little")
    pad = np.zeros((*packed.shape[:-1], 1), dtype=np.uint8)
    return np.concatenate([packed, pad], axis=-1).view("<u8")[..., 0]


def _grow(b: Any) -> Any:
    return (((b & _NOT_Y6) << 1) | ((b & _NOT_Y0) >> 1) | (b << 7) | (b >> 7)) & _FULL


def ball_route(image: np.ndarray) -> np.ndarray | np.bool_:
    """The ``ball_route`` state of one 7x7x3 view or a batch ``(..., 7, 7, 3)``; see the spec card."""
    if image.ndim == 3 and (image[3, 5, 0] != EMPTY or image[3, 6, 0] == EMPTY):  # one view: nothing to drop, or nowhere
        return np.False_
    t = image[..., 0]
    ball = _bits((t == BALL) & (image[..., 1] == BLUE))
    if t.ndim == 2 and not ball:
        return np.False_
    passable = _bits((t == EMPTY) | ((t == DOOR) & (image[..., 2] == OPEN))) & (_FULL ^ _FRONT)
    if t.ndim == 2:  # one view: Python ints
        reach, grown = 0, _AGENT
        while grown != reach:  # breadth-first flood fill from the agent's cell, avoiding the front cell
            reach, grown = grown, grown | (_grow(grown) & passable)
        return np.bool_(reach & _grow(ball) != 0)
    can_drop = (t[..., 3, 5] == EMPTY) & (t[..., 3, 6] != EMPTY)  # batches only: a single view got here only if it can drop
    boards = np.full(t.shape[:-2], _AGENT, dtype=np.uint64)
    while True:  # the same flood fill on a batch of boards
        more = boards | (_grow(boards) & passable)
        if np.all(more == boards):
            return can_drop & ((boards & _grow(ball)) != 0)
        boards = more


DropRule = Literal["ball_route", "local"]
DropAutofire = Literal["ball_beside", "legal"]


def make_bn(*, drop_rule: DropRule = "ball_route", drop_autofire: DropAutofire = "ball_beside") -> PreconditionBN:
    """The precondition BN of ObstructedMaze-1Dlh (paper Table 2): 3 nav, 5 structural, 9 predicates + 1.

    Args:
        drop_rule: ``"ball_route"`` (default): a drop is legal on a simple cell or where the ball
            stays reachable (``front_droppable``, spec card); ``"local"``: on a simple cell only.
        drop_autofire: ``"ball_beside"`` (default): SV auto-fires ``drop_key`` only with the ball
            beside the agent (``fire_when``; adds the predicate ``ball_beside``); ``"legal"``:
            wherever it is legal (the paper's SV). ``drop_rule="local",
            drop_autofire="legal"`` is the BN of the commits before 1e5bccf.
    """
    if drop_rule not in ("ball_route", "local"):
        raise ValueError(f"unknown drop_rule {drop_rule!r}; use 'ball_route' or 'local'")
    if drop_autofire not in ("ball_beside", "legal"):
        raise ValueError(f"unknown drop_autofire {drop_autofire!r}; use 'ball_beside' or 'legal'")
    states = [
        State("front", lambda o: o["image"][..., 3, 5, :], doc="cell in front (type, colour, state)"),
        State("carried", lambda o: o["image"][..., 3, 6, 0], doc="type of the carried object"),
        State("front_ring", lambda o: o["image"][..., 2:5, 4:7, 0], doc="types of the 3x3 block centred on the front cell"),
    ]
    if drop_rule == "ball_route":
        states.append(State("ball_route", lambda o: ball_route(o["image"]),
                            doc="the ball is in view and reachable without the front cell"))
        droppable = Predicate("front_droppable", ("front", "front_ring", "ball_route"),
                              lambda f, r, b: _droppable(f, r) | ((f[..., 0] == EMPTY) & b))
    else:
        droppable = Predicate("front_droppable", ("front", "front_ring"), _droppable)
    predicates = [
        Predicate("front_is_box", ("front",), lambda f: f[..., 0] == BOX),
        Predicate("front_is_key", ("front",), lambda f: f[..., 0] == KEY),
        Predicate("front_is_locked_door", ("front",), lambda f: (f[..., 0] == DOOR) & (f[..., 2] == LOCKED)),
        Predicate("front_is_open_door", ("front",), lambda f: (f[..., 0] == DOOR) & (f[..., 2] == OPEN)),
        Predicate("front_is_ball", ("front",), lambda f: (f[..., 0] == BALL) & (f[..., 1] == BLUE)),
        droppable,
        Predicate("carrying_key", ("carried",), lambda c: c == KEY),
        Predicate("carrying_ball", ("carried",), lambda c: c == BALL),
        Predicate("hands_empty", ("carried",), lambda c: c == EMPTY),
    ]
    if drop_autofire == "ball_beside":
        states.append(State("sides", lambda o: o["image"][..., 2:5:2, 6, :2], doc="the agent's side cells (type, colour)"))
        predicates.append(Predicate("ball_beside", ("sides",),
                                    lambda c: ((c[..., 0] == BALL) & (c[..., 1] == BLUE)).any(axis=-1)))
    subgoals = [
        Subgoal("box_opened", "front_is_key | carrying_key", latch=True),
        Subgoal("key_held", "carrying_key", latch=True),
        Subgoal("door_opened", "front_is_open_door", latch=True),
        Subgoal("key_dropped", "door_opened & hands_empty", latch=True),
        Subgoal("ball_held", "carrying_ball"),
    ]
    structural = [
        StructuralAction("toggle_box", TOGGLE, "front_is_box & ~box_opened", serves="box_opened",
                         effect="front_is_key"),
        StructuralAction("pickup_key", PICKUP, "front_is_key & hands_empty & ~door_opened", serves="key_held",
                         effect="carrying_key"),
        StructuralAction("toggle_door", TOGGLE, "front_is_locked_door & carrying_key", serves="door_opened",
                         effect="front_is_open_door"),
        StructuralAction("drop_key", DROP, "carrying_key & door_opened & front_droppable", serves="key_dropped",
                         fire_when="ball_beside" if drop_autofire == "ball_beside" else None,
                         effect="hands_empty & front_is_key"),
        StructuralAction("pickup_ball", PICKUP, "front_is_ball & hands_empty & door_opened", serves="ball_held",
                         effect="carrying_ball"),
    ]
    return PreconditionBN(
        name="obstructed-maze-1dlh",
        n_actions=7,
        states=states,
        predicates=predicates,
        subgoals=subgoals,
        structural=structural,
        navigation=(0, 1, 2),
        noop_action=DONE,
        action_names=ACTION_NAMES,
        memo_key=_route_key if drop_rule == "ball_route" else _patch_key,
    )


# The bytes of a view (image[x, y, c] is byte 21x + 3y + c) that the local states read, unpacked
# straight from the array's buffer (one C call: cheaper than copying and slicing the view's bytes,
# and this runs on every step): the types of the 3x3 patch image[2:5, 4:7] column by column
# (front_ring, hence front and carried), each followed by what else a state reads of that cell:
# the colour of the side cell image[2, 6], the front cell's colour and state, the colour of the
# side cell image[4, 6]. Leaving the other bytes out (colours and states the BN never reads)
# makes memo misses rarer.
_LOCAL = struct.Struct("54xB2xB2xBB13xB2xBBBB14xB2xB2xBB")
_KEY_FRONT, _KEY_CARRIED = 5, 8  # positions of the front cell's and the carried object's types in the key
# (type, colour) of the blue ball as consecutive bytes of a view: 6 is never a colour (0-5) or a state (0-2)
_BLUE_BALL = bytes((BALL, BLUE))


def _patch_key(obs: Any) -> tuple[int, ...]:
    """The bytes the local states (``front``, ``carried``, ``front_ring``, ``sides``) read."""
    try:
        return _LOCAL.unpack_from(obs["image"])
    except (BufferError, ValueError):  # an array that is not C-contiguous
        return _LOCAL.unpack_from(obs["image"].tobytes())


def _route_key(obs: Any) -> tuple[int, ...] | bytes:
    """The local states' bytes, or the whole view where ``ball_route`` can hold (it reads all of it).

    The two never collide (a tuple vs bytes). The whole view is the key only while a drop is
    possible with the blue ball in view, so its flood fill runs on a memo miss only, rarely.
    """
    image = obs["image"]
    try:
        key = _LOCAL.unpack_from(image)
    except (BufferError, ValueError):  # an array that is not C-contiguous
        key = _LOCAL.unpack_from(image.tobytes())
    if key[_KEY_FRONT] == EMPTY and key[_KEY_CARRIED] != EMPTY:
        view: bytes = image.tobytes()
        if _BLUE_BALL in view:
            return view
    return key


class FlatObservation(gym.ObservationWrapper[np.ndarray, Any, Any], gym.utils.RecordConstructorArgs):
    """One-hot the 7x7 view (type 11, colour 6, state 3 per cell) + direction (4) into a float32 vector.

    A ``"precond"`` key (from :class:`~precondrl.placements.PreconditionFeatures`) is appended last,
    so a policy can split it off with ``obs[..., -n_precond:]``.
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict):
            raise TypeError(f"FlatObservation wraps a Dict observation space (MiniGrid's), got {space!r}")
        self.n_precond = int(np.prod(space["precond"].shape or (0,))) if "precond" in space.spaces else 0
        self.base_dim = 7 * 7 * 20 + 4
        dim = self.base_dim + self.n_precond
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(dim,), dtype=np.float32)
        # one-hot slot of (cell, channel, value) = 20 * cell + channel offset + min(value, cap)
        self._base = (np.arange(49)[:, None] * 20 + np.array([0, 11, 17])).ravel()
        self._cap = np.tile(np.array([10, 5, 2], dtype=np.uint8), 49)

    def observation(self, observation: Any) -> np.ndarray:
        """MiniGrid's Dict observation one-hot encoded as a float vector (precondition bits appended)."""
        out = np.zeros(self.base_dim + self.n_precond, dtype=np.float32)
        out[self._base + np.minimum(observation["image"].reshape(147), self._cap)] = 1.0
        out[980 + int(observation["direction"])] = 1.0
        if self.n_precond:
            out[self.base_dim:] = observation["precond"]
        return out


Placement = Literal["baseline", "sv", "sv_block", "se", "sl", "maskable_ppo", "raw"]


def make_env(
    placement: Placement = "baseline",
    *,
    max_steps: int = DEFAULT_MAX_STEPS,
    flat: bool = True,
    tracer: Any = None,
    bn: PreconditionBN | None = None,
    bn_flip_p: float = 0.0,
    truth_tracer: Any = None,
) -> gym.Env[Any, Any]:
    """Build ObstructedMaze-1Dlh for a placement.

    * ``raw``: the plain minigrid env (no BN at all, dict observations).
    * ``baseline`` / ``maskable_ppo``: an :class:`Observer` (nothing gated; traced, masks exposed).
    * ``sv``: a :class:`Verifier` (full action space); ``sv_block``: one that never auto-fires.
    * ``se``: an :class:`Enforcer` (Discrete(3)); g* is appended to the observation.
    * ``sl``: an :class:`Observer` with phi, sigma, g* appended to the observation.

    ``bn_flip_p > 0`` (``--env-set bn_flip_p=P``) gives the placement a
    :class:`~precondrl.core.noisy.NoisyBN` that misreads each predicate with probability P, and
    puts an :class:`Observer` with the true BN underneath it: its trace (``truth_tracer``; giving
    one builds this stack at P = 0 too) counts the structural actions that ran while their true
    rule was false as ``illegal``.
    """
    import minigrid  # noqa: F401  (registers the MiniGrid ids)

    from precondrl.core.noisy import NoisyBN
    from precondrl.placements.wrappers import Enforcer, Observer, PreconditionFeatures, Verifier

    env = gym.make(ENV_ID, max_steps=max_steps)
    if placement == "raw":
        return env
    bn = bn or make_bn()
    if bn_flip_p or truth_tracer is not None:
        env = Observer(env, bn, tracer=truth_tracer)
        bn = NoisyBN(bn, bn_flip_p, seed=0)  # re-seeded by every reset(seed=...)
    if placement == "se":
        env = PreconditionFeatures(Enforcer(env, bn, tracer=tracer), include="subgoal")
    elif placement in ("sv", "sv_block"):
        env = Verifier(env, bn, tracer=tracer, autofire=placement == "sv")
    elif placement == "sl":
        env = PreconditionFeatures(Observer(env, bn, tracer=tracer), include="all")
    elif placement in ("baseline", "maskable_ppo"):
        env = Observer(env, bn, tracer=tracer)
    else:
        raise ValueError(f"unknown placement {placement!r}; use one of raw, baseline, sv, sv_block, se, sl, maskable_ppo")
    return FlatObservation(env) if flat else env


_DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))  # minigrid's DIR_TO_VEC: right, down, left, up


class ScriptedSolver:
    """A scripted solver of ObstructedMaze-1Dlh on the real grid (a test oracle, not a learner).

    Each step it picks the next object from the env's own state (the box, the key, the locked door,
    then the blue ball), walks to face it by breadth-first search over (cell, direction) poses with
    left/right/forward, and acts on it. Between the door and the ball it has to drop the key: it
    drops where the BN allows it (``drop_key`` legal in the wrapper's evaluation) and takes seeded
    random navigation steps until then. Called as ``policy(obs, env)`` on a wrapped env
    (:class:`~precondrl.placements.wrappers.Observer` or :class:`~precondrl.placements.wrappers.Enforcer`);
    ``reset(seed)`` seeds its random steps.

    Args:
        navigation_only: return SE navigation indices (``left``, ``right``, ``forward`` = 0, 1, 2)
            and leave every structural action to the BN (under
            :class:`~precondrl.placements.wrappers.Enforcer`); where it would act, it turns left.

    Example:
        >>> env = Observer(make_env("raw"), make_bn())  # doctest: +SKIP
        >>> solver = ScriptedSolver(); solver.reset(0); obs, _ = env.reset(seed=0)  # doctest: +SKIP
        >>> env.step(solver(obs, env))  # doctest: +SKIP
    """

    def __init__(self, navigation_only: bool = False) -> None:
        self.navigation_only = navigation_only
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        """Seed the random navigation steps of the next episode."""
        self._rng = np.random.default_rng(seed)

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> int:
        """The next action of the scripted solution, read from the unwrapped env's grid."""
        from minigrid.core.world_object import Ball, Box, Door, Key

        u: Any = env.unwrapped
        cells: dict[str, list[tuple[int, int]]] = {"box": [], "key": [], "locked": [], "ball": []}
        for x in range(u.width):
            for y in range(u.height):
                c = u.grid.get(x, y)
                if isinstance(c, Box):
                    cells["box"].append((x, y))
                elif isinstance(c, Key):
                    cells["key"].append((x, y))
                elif isinstance(c, Door) and c.is_locked:
                    cells["locked"].append((x, y))
                elif isinstance(c, Ball) and c.color == "blue":
                    cells["ball"].append((x, y))
        carrying = u.carrying
        if isinstance(carrying, Key) and not cells["locked"]:  # the door is open: drop the key where the BN allows
            ev = env.get_wrapper_attr("evaluation")
            if not self.navigation_only and ev.action_mask[DROP]:
                return DROP
            return int(self._rng.integers(3))
        if isinstance(carrying, Key):
            target, act = cells["locked"], TOGGLE
        elif carrying is None and cells["locked"]:
            target, act = (cells["key"], PICKUP) if cells["key"] else (cells["box"], TOGGLE)
        else:
            target, act = cells["ball"], PICKUP
        front = tuple(int(v) for v in u.front_pos)
        if front in target:
            return LEFT if self.navigation_only else act
        step = _first_step(u, set(target))
        return int(self._rng.integers(3)) if step is None else step


def _first_step(u: Any, targets: set[tuple[int, int]]) -> int | None:
    """The first of a shortest left/right/forward sequence to a pose facing one of ``targets`` (None: none)."""
    from collections import deque

    start = (int(u.agent_pos[0]), int(u.agent_pos[1]), int(u.agent_dir))
    first: dict[tuple[int, int, int], int | None] = {start: None}
    todo = deque([start])
    while todo:
        x, y, d = pose = todo.popleft()
        dx, dy = _DIRS[d]
        if (x + dx, y + dy) in targets:
            return first[pose]
        moves = [(LEFT, (x, y, (d - 1) % 4)), (RIGHT, (x, y, (d + 1) % 4))]
        ahead = u.grid.get(x + dx, y + dy)
        if ahead is None or ahead.can_overlap():
            moves.append((FORWARD, (x + dx, y + dy, d)))
        for a, nxt in moves:
            if nxt not in first:
                first[nxt] = a if first[pose] is None else first[pose]
                todo.append(nxt)
    return None
