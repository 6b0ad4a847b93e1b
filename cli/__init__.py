"""The ``dino`` command: one sub-command per service, and ``up`` to run them all."""
