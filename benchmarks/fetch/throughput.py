"""SAC+HER training throughput on FetchPickAndPlace-v4 (SE env), side by side in one process.

Usage: python benchmarks/fetch/throughput.py [STEPS] [REPEATS] [ROW ...] > throughput.json
(no ROW: every row below)

Rows: the raw env's steps/s (random actions), SB3 SAC at its defaults for HER (one gradient step per env
step, train_freq 1; on one torch thread, as every row, and as ``sb3_default_2t`` on torch's own default
of one thread per core, 2 here), sbx SAC with the same schedule, and sbx SAC with train_freq =
gradient_steps = 16 (still one gradient step per env step, run as one jitted call). Every row uses the
shared SACHERConfig otherwise ([256, 256], batch 256, HER future k=4). Then the
apparatus the later Fetch results use (fetch_variant.sh): utd2-ln (sbx 16 env steps / 32 gradient steps,
LayerNorm critics, random_eps 0.3, actor EMA) and deep-utd2-ln (the same with net_arch [256, 256, 256]);
they do twice the gradient steps per env step of the others. ``deep_utd2_ln_ebp_rank`` adds rank-based
energy prioritisation of the HER replay (the apparatus of the latest rows, ``her_priority=energy_rank``)
and ``sb3_deep_utd2_ln_ebp_rank`` runs that same algorithm and schedule on SB3's torch SAC, so that the
backend's share of the speed is measured at identical sample efficiency (``_2t``: on 2 torch threads).
Rows alternate so machine noise hits all of them; each is timed after its own 1,000 warm-up steps
(learning_starts) plus 200 trained ones.
"""

import json
import sys
import time

import numpy as np

from precondrl.agents.sac_her import SACHERAgent, SACHERConfig
from precondrl.domains.fetch import make_env

STEPS = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
REPEATS = int(sys.argv[2]) if len(sys.argv) > 2 else 2
VARIANTS = {"sb3_default": dict(backend="sb3"), "sb3_default_2t": dict(backend="sb3", torch_threads=2),
            "sbx_1": dict(backend="sbx"),
            "sbx_16": dict(backend="sbx", train_freq=16, gradient_steps=16)}
LN = dict(backend="sbx", train_freq=16, gradient_steps=32, critic_layer_norm=True, random_eps=0.3, policy_ema=0.995)
DEEP = LN | dict(net_arch=(256, 256, 256))
EBP = DEEP | dict(her_priority="energy_rank")
VARIANTS |= {"utd2_ln": LN, "deep_utd2_ln": DEEP, "deep_utd2_ln_ebp_rank": EBP,
             "sb3_deep_utd2_ln_ebp_rank": EBP | dict(backend="sb3"),
             "sb3_deep_utd2_ln_ebp_rank_2t": EBP | dict(backend="sb3", torch_threads=2)}
if len(sys.argv) > 3:
    unknown = set(sys.argv[3:]) - set(VARIANTS)
    if unknown:
        sys.exit(f"unknown rows {sorted(unknown)}; choose from {sorted(VARIANTS)}")
    VARIANTS = {k: VARIANTS[k] for k in sys.argv[3:]}


def raw_rate(steps: int) -> float:
    env = make_env("raw")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def train_rate(kw: dict, steps: int) -> float:
    cfg = SACHERConfig(total_steps=1200, eval_every=10**9, checkpoint_every=10**9, buffer_size=200_000, **kw)
    agent = SACHERAgent(lambda: make_env("se"), cfg)
    agent.learn()  # warm-up: 1,000 random steps + 200 trained (and JAX compilation)
    t = time.perf_counter()
    agent.model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t)


rows: dict[str, list[float]] = {"raw_env": [], **{k: [] for k in VARIANTS}}
for _ in range(REPEATS):
    rows["raw_env"].append(raw_rate(5000))
    for name, kw in VARIANTS.items():
        rows[name].append(train_rate(kw, STEPS))
        print(name, round(rows[name][-1], 1), file=sys.stderr, flush=True)
mean = {k: float(np.mean(v)) for k, v in rows.items()}
out = {"steps_per_row": STEPS, "repeats": REPEATS, "steps_per_s": rows, "mean_steps_per_s": mean,
       "speedup_vs_sb3_default": {k: mean[k] / mean["sb3_default"] for k in VARIANTS},
       "train_to_raw": {k: mean[k] / mean["raw_env"] for k in VARIANTS}}
print(json.dumps(out, indent=1))
