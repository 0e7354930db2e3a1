"""The whole suite's settings: under pytest-xdist (``pytest -n 2``, the README's command) each worker
computes with one thread, so that the two workers share the two cores instead of oversubscribing them
(torch's OpenMP threads spin-wait: with two threads a worker the Blocker's oracle test took 8x as long)."""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["OMP_NUM_THREADS"] = "1"  # also the job and server processes the tests start
    import torch

    torch.set_num_threads(1)
