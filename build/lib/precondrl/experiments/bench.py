"""BN overhead: raw env steps/s vs SE-wrapped steps/s, measured side by side in one run.

SE changes the dynamics (it fires structural actions), so a raw env fed the same random
navigation actions would follow other trajectories (other episode lengths, other reset
counts). To measure only the wrapper's cost, each chunk first runs SE on a seeded random
navigation sequence, then replays on the raw env exactly the actions SE executed, with the same
reset seeds. Both runs go through the same loop (:func:`_run`): the actions SE executed are
read afterwards from its trace (SE's own record of every structural firing), so no
bookkeeping is timed on one side only. Chunks alternate, and the median of the per-chunk
ratios is reported, which is robust to the noise of a shared machine, with a bootstrap 95 %
interval over chunks. Short chunks measure SE and raw closer together in time: on a noisy machine
``steps=100`` with many chunks gives a far tighter interval than a few long chunks.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from precondrl.core.trace import TraceEvent
from precondrl.experiments.registry import get_domain

__all__ = ["overhead"]


def _run(env: Any, actions: list[int], seeds: list[int]) -> tuple[tuple[float, float], list[int]]:
    """Step ``env`` (resetting with the next seed after each episode end); CPU and wall time, and the ends."""
    env.reset(seed=seeds[0])
    k, ends = 1, []
    t0, w0 = time.process_time(), time.perf_counter()
    for i, a in enumerate(actions):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            ends.append(i)
            env.reset(seed=seeds[k])
            k += 1
    return (time.process_time() - t0, time.perf_counter() - w0), ends


def _executed(nav: tuple[int, ...], actions: list[int], seeds: list[int], ends: list[int],
              events: list[TraceEvent]) -> list[int]:
    """The env actions SE ran: its navigation actions, except where its trace says otherwise."""
    out = [nav[a] for a in actions]
    starts = [0] + [e + 1 for e in ends]
    episode: dict[int | None, int] = {s: j for j, s in enumerate(seeds)}  # the seeds of one chunk are distinct
    for ev in events:
        out[starts[episode[ev.reset_seed]] + ev.step] = ev.executed_action
    return out


def overhead(env_id: str, steps: int = 5_000, repeats: int = 12, seed: int = 0) -> dict[str, Any]:
    """Raw and SE-wrapped steps/s (medians over alternating chunks) and the median ratio, with the CPU they ran on.

    The ratio depends on the CPU (the wrapper's cost is mostly cache misses after the env's own step), so
    compare ratios measured on one CPU model only.
    """
    dom = get_domain(env_id)
    from precondrl.core.trace import MemoryTracer
    from precondrl.experiments.runs import cpu_model
    from precondrl.placements.wrappers import Enforcer

    raw = dom.make_env("raw")
    trace = MemoryTracer()
    se = Enforcer(dom.make_env("raw"), dom.make_bn(), tracer=trace)
    rng = np.random.default_rng(seed)
    if not isinstance(se.action_space, gym.spaces.Discrete):
        raise TypeError(f"overhead times discrete navigation spaces; {env_id!r} has {se.action_space!r}")
    n_nav = int(se.action_space.n)
    t_raw, t_se = [], []
    for r in range(repeats):
        actions = [int(a) for a in rng.integers(n_nav, size=steps)]
        seeds = list(range(seed * 1_000_000 + r * steps, seed * 1_000_000 + (r + 1) * steps + 1))
        trace.events.clear()
        ts, ends = _run(se, actions, seeds)
        tr, raw_ends = _run(raw, _executed(se.bn.navigation, actions, seeds, ends, trace.events), seeds)
        if raw_ends != ends:
            raise RuntimeError(f"{env_id}: the raw replay of SE's executed actions ended episodes at steps {raw_ends}, "
                               f"SE at {ends}; the env is not deterministic given seed and actions")
        t_se.append(ts)
        t_raw.append(tr)
    cpu_raw, cpu_se = np.array([t[0] for t in t_raw]), np.array([t[0] for t in t_se])
    wall_raw, wall_se = np.array([t[1] for t in t_raw]), np.array([t[1] for t in t_se])
    ratio = cpu_raw / cpu_se
    # how precise the median is: a bootstrap over chunks (seeded, so the report is reproducible)
    boot = np.median(np.random.default_rng(seed).choice(ratio, (1000, ratio.size)), axis=1)
    return {"env_id": env_id, "cpu": cpu_model(), "steps_per_chunk": steps, "chunks": repeats, "clock": "process CPU time",
            "raw_steps_per_s": round(steps / float(np.median(cpu_raw)), 1),
            "se_steps_per_s": round(steps / float(np.median(cpu_se)), 1),
            "ratio_median": round(float(np.median(ratio)), 4),
            "ratio_median_ci95": [round(float(q), 4) for q in np.percentile(boot, [2.5, 97.5])],
            "ratio_total": round(float(cpu_raw.sum() / cpu_se.sum()), 4),
            "ratio_min": round(float(ratio.min()), 4), "ratio_max": round(float(ratio.max()), 4),
            "wall_raw_steps_per_s": round(steps / float(np.median(wall_raw)), 1),
            "wall_se_steps_per_s": round(steps / float(np.median(wall_se)), 1),
            "wall_ratio_median": round(float(np.median(wall_raw / wall_se)), 4)}
