"""Agents: PPO + RND, SAC + HER, the goal-conditioned graph nets and their replay, the run-file helpers."""
