"""What a Fetch run's replay buffer shows about exploration: per 100k steps, how often the cube moved,
was lifted, ended closer to the goal, and how often it was solved (training episodes, exploration on)
for goals on the table and in the air. Usage: python benchmarks/fetch/replay_stats.py RUN_DIR [WINDOW]
(WINDOW: env steps per row, default 100000).

Reads RUN_DIR/replay_buffer.pkl (the env's own achieved/desired goals, so use it on runs whose
policy sees the env goal: baseline, sv, se; the g*-target rows relabel the goals).
"""
import pickle
import sys

import numpy as np

buf = pickle.load(open(f"{sys.argv[1]}/replay_buffer.pkl", "rb"))  # noqa: SIM115
n = buf.buffer_size if buf.full else buf.pos
ag = buf.observations["achieved_goal"][:n, 0]
dg = buf.observations["desired_goal"][:n, 0]
# Episodes from the buffer's own bookkeeping, not from 50-step blocks: a resume from the pickle cuts
# an episode short (49 steps), which would shift every later block by one step.
length = buf.ep_length[:n, 0]
starts = np.unique(buf.ep_start[:n, 0][length > 0])  # complete episodes
idx = np.minimum(starts[:, None] + np.arange(50), (starts + length[starts] - 1)[:, None])
ag, dg = ag[idx], dg[idx]  # (episodes, 50, 3); a short episode repeats its last step
ep = len(starts)
disp = np.linalg.norm(ag - ag[:, :1], axis=-1).max(axis=1)
lift = (ag[..., 2] - ag[:, :1, 2]).max(1)
final = np.linalg.norm(ag[:, -1] - dg[:, -1], axis=-1)
closer = final < np.linalg.norm(ag[:, 0] - dg[:, 0], axis=-1) - 0.02
solved = final < 0.05  # the env's is_success at the last step
air = dg[:, -1, 2] > ag[:, 0, 2] + 1e-3  # half of v4's goals float 0-45 cm above the cube's resting height
per = int(sys.argv[2]) // 50 if len(sys.argv) > 2 else 2000  # episodes per row
for a in range(0, ep, per):
    s = slice(a, a + per)
    print(f"steps {a * 50 // 1000}k-{(a + per) * 50 // 1000}k: cube moved >5cm {100 * (disp[s] > 0.05).mean():.1f}%, "
          f"lifted >2cm {100 * (lift[s] > 0.02).mean():.1f}%, ended >2cm closer to goal {100 * closer[s].mean():.1f}%, "
          f"solved: table goals {100 * solved[s][~air[s]].mean():.1f}%, air goals {100 * solved[s][air[s]].mean():.1f}%")
