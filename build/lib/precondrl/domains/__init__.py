"""Domains: each a spec card, its precondition BN and an env factory (ObstructedMaze, Fetch, the Astoria taxi)."""
