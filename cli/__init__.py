"""The ``dino`` command: one sub-command per service, and ``up`` to run them all."""
import os

# numpy's BLAS on one thread, set before numpy loads: the actor's batch-1 forward pass is
# faster so (actor/inference.py), and the services share the machine's cores.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
