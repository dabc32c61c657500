"""SE's overhead with parts of its hot path swapped out, through ``precondrl bench overhead``'s own loop.

Variants (patched into :class:`~precondrl.placements.wrappers.Observer` for the measurement only):
  A  the code as it is;
  B  the memo key unpacked from ``image.tobytes()`` (no numpy buffer export);
  C  the memo key = the whole view's bytes (no struct unpack; more distinct keys);
  D  the mask handed out as a row of a per-node block of 256 copies (no ``ndarray.copy`` per step);
  E  the cached mask itself, shared between steps (what Gymnasium's ``check_env`` rejects: an upper bound).
Usage: python benchmarks/overhead/variants.py A,B,C,D,E,A,B,C,D,E CHUNKS   (chunks of 100 steps each)
"""

import sys
from typing import Any

import numpy as np

import precondrl.placements.transitions as transitions
from precondrl.domains import obstructed_maze as om
from precondrl.experiments import bench
from precondrl.placements import wrappers as w

_PLAIN_STEP, _PLAIN_NODE, _INIT = w.Observer.step, transitions.Node, w.Observer.__init__


class _PoolNode(transitions.Node):
    __slots__ = ("rows",)


def _pool_mask(node: Any) -> np.ndarray:
    try:
        return next(node.rows)
    except (AttributeError, StopIteration):
        node.rows = iter(np.tile(node.mask, (256, 1)))
        return next(node.rows)


def _step_with(mask_of: Any) -> Any:
    """Observer.step with ``mask_of(node)`` in place of ``node.mask.copy()``."""

    def step(self: Any, action: Any) -> Any:
        node = self._node
        hit = node.decisions.get(action) if type(action) in w._ID_TYPES else None
        executed, d = hit or self._decision(action, node)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        event = None if d is None else self._record(self.policy_to_env(action), d, node.ev)
        self._step += 1
        mk = self._memo_key(obs)
        node = node.next.get(mk) or self._transition(node, obs, mk)
        self._node = node
        info[w.MASK_KEY] = mask_of(node)
        info[w.INFO_KEY] = node.info.copy() if event is None else {**node.info, "event": event}
        if terminated or truncated:
            info[w.INFO_KEY]["episode"] = dict(self.episode_counts)
        return obs, reward, terminated, truncated, info

    return step


_KEYS = {"B": lambda obs: om._LOCAL.unpack_from(obs["image"].tobytes()), "C": lambda obs: obs["image"].tobytes()}
_STEPS = {"D": (_step_with(_pool_mask), _PoolNode), "E": (_step_with(lambda node: node.mask), _PLAIN_NODE)}


def _use(variant: str) -> None:
    w.Observer.step, transitions.Node = _STEPS.get(variant, (_PLAIN_STEP, _PLAIN_NODE))
    key = _KEYS.get(variant)

    def init(self: Any, *args: Any, **kwargs: Any) -> None:
        _INIT(self, *args, **kwargs)
        if key is not None:
            self._memo_key = key

    w.Observer.__init__ = init  # type: ignore[method-assign]


if __name__ == "__main__":
    for v in sys.argv[1].split(","):
        _use(v)
        r = bench.overhead("minigrid-om-1dlh", steps=100, repeats=int(sys.argv[2]), seed=len(v))
        print(v, r["raw_steps_per_s"], r["ratio_median"], r["ratio_median_ci95"], flush=True)
