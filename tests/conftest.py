"""Test-wide settings."""

import importlib.util

if importlib.util.find_spec("torch") is not None:
    import torch

    # One thread: two torch threads on a 2-core machine with anything else running spend most of
    # their time waiting for each other (a 100x slowdown here), and tests need no parallelism.
    torch.set_num_threads(1)
