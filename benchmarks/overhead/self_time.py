"""The SE wrapper's own time per step: SE's step minus the wrapped env's step, timed in one loop.

The wrapped env is put behind a timing layer (a call and two clock reads, about 0.3 us, counted as
the wrapper's), so the two times come from the same steps: no replay, no second process.
Usage: python benchmarks/overhead/self_time.py [STEPS]   (default 30000, after as many warm-up steps)
"""

import sys
import time
from typing import Any

import numpy as np

from precondrl.experiments.registry import get_domain
from precondrl.placements.wrappers import Enforcer


class _Timed:
    """Forwards step and reset to ``env``, adding the seconds spent in ``env.step`` to ``self.seconds``."""

    def __init__(self, env: Any) -> None:
        self.env, self.seconds = env, 0.0

    def step(self, action: int) -> Any:
        t = time.perf_counter()
        out = self.env.step(action)
        self.seconds += time.perf_counter() - t
        return out

    def reset(self, **kw: Any) -> Any:
        return self.env.reset(**kw)


def main(steps: int) -> None:
    dom = get_domain("minigrid-om-1dlh")
    se = Enforcer(dom.make_env("raw"), dom.make_bn())
    inner, rng = se.env, np.random.default_rng(0)

    def run(n: int, seed: int) -> float:
        se.reset(seed=seed)
        total = 0.0
        for a in rng.integers(3, size=n):
            t = time.perf_counter()
            _, _, term, trunc, _ = se.step(int(a))
            total += time.perf_counter() - t
            if term or trunc:
                seed += 1
                se.reset(seed=seed)
        return total

    run(steps, 1_000_000)  # warm-up on other seeds: the BN's and the wrapper's memos in their steady state
    timed = se.env = _Timed(inner)
    total = run(steps, 0)
    print(f"per step: SE {total / steps * 1e6:.1f} us, the env's step {timed.seconds / steps * 1e6:.1f} us, "
          f"the wrapper {(total - timed.seconds) / steps * 1e6:.2f} us ({timed.seconds / total:.4f} x)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30_000)
