"""envs/sim."""
