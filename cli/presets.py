"""Named sets of settings. ``best`` is every service's own defaults (the best configuration
measured: Double DQN, dueling heads, 3 actions, 3-step returns, batch 32, 2 samples per
insert, a replay of 500,000); the others change some.

A preset names fields by their settings-field name (a name two services share, such as
``n_actions``, means the same thing to both). Flags and DINO_* variables override a preset.
"""
from __future__ import annotations

import os

from .flags import flag_value

DEFAULT = "best"

PRESETS: dict[str, dict] = {
    "best": {},
    # The paper's hyperparameters (its DQN; --algo ddqn / esarsa for its others): 2 actions, plain
    # Q-network, one-step MSE targets, batch 16, Adam 1e-4, gamma 0.99, 50,000 transitions,
    # 1,000 observed before training, epsilon 0.1 -> 0.0001 over 100,000 steps. The paper
    # trained one batch per env step (16 samples per insert), which here would hold the
    # actor to its 9-15 steps/s; 1 sample per insert keeps the same updates per sample.
    "paper": {
        "algo": "dqn", "n_actions": 2, "dueling": False, "n_step": 1, "loss": "mse", "max_grad_norm": 0.0,
        "batch_size": 16, "lr": 1e-4, "gamma": 0.99, "target_sync": 1_000,
        "epsilon_start": 0.1, "epsilon_final": 0.0001, "explore_steps": 100_000,
        "capacity": 50_000, "min_size": 1_000, "samples_per_insert": 1.0, "prioritized": False,
    },
}


def preset_name(argv: list[str]) -> str:
    """The preset asked for by ``--preset NAME`` (or ``--preset=NAME``), else DINO_PRESET."""
    name = flag_value(argv, "--preset")
    return os.environ.get("DINO_PRESET", DEFAULT) if name is None else name
