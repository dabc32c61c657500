"""Early Q divergence in Fetch runs, read from their TensorBoard logs.

Usage: python benchmarks/fetch/divergence.py RUN_DIR...

Per run: the largest critic loss and where, the most negative actor loss (about -max Q: with
rewards in {-1, 0} and gamma 0.95 a sound Q lies in [-20, 0], so an actor loss far below -20 means
Q has diverged), the largest entropy coefficient after the first 5 logs (it starts at 1 and should
only fall), and the run's final evaluated success (its own placement's eval file).
"""
import glob
import json
import os
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def scalars(run: str, tag: str) -> list[tuple[int, float]]:
    out: list[tuple[int, float]] = []
    for f in sorted(glob.glob(f"{run}/tb/**/events*", recursive=True)):
        ea = EventAccumulator(f, size_guidance={"scalars": 0})
        ea.Reload()
        if tag in ea.Tags()["scalars"]:
            out += [(e.step, e.value) for e in ea.Scalars(tag)]
    return out


print(f"{'run':58s} {'max critic loss':>20s} {'min actor loss':>16s} {'peak ent_coef':>15s} {'final':>6s}")
for run in sys.argv[1:]:
    critic, actor, ent = (scalars(run, f"train/{t}") for t in ("critic_loss", "actor_loss", "ent_coef"))
    if not critic:
        print(f"{run:58s} (no TensorBoard scalars)")
        continue
    (cs, cv), (as_, av), (es, ev) = max(critic, key=lambda t: t[1]), min(actor, key=lambda t: t[1]), \
        max(ent[5:] or ent, key=lambda t: t[1])
    placement = json.load(open(f"{run}/config.json")).get("placement", "")  # noqa: SIM115
    ev_file = f"{run}/eval_{placement}.json"
    final = f"{json.load(open(ev_file))['success_rate']:.2f}" if os.path.exists(ev_file) else "-"  # noqa: SIM115
    print(f"{run:58s} {cv:12.1f} @ {cs // 1000:3d}k {av:9.1f} @ {as_ // 1000:3d}k {ev:8.3f} @ {es // 1000:3d}k {final:>6s}")
