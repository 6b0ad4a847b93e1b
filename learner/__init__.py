"""The learner service: trains the Q-network from replayed batches and broadcasts weights."""
