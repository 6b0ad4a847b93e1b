"""The replay service: a frame-deduplicated ring of transitions, sampled over Zenoh."""
