"""Where the BN enters an agent: the SV verifier, SE enforcer and SL learner wrappers, gates, vector envs."""
