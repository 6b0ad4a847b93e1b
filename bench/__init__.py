"""Benchmarks: each prints a final JSON line with its figures (``dino bench NAME``)."""
import os

# As for ``dino`` (cli/__init__.py), when a benchmark runs as ``python -m bench.NAME``.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
