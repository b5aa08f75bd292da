"""Fixtures of the pose-network tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _few_threads():
    """Two torch threads in every pose-network test: CI machines share their cores, and more
    threads than cores slow small ops down many times over (idle OpenMP threads sleep rather
    than spin: ``OMP_WAIT_POLICY=PASSIVE``, set in ``tests/conftest.py``). The one definition:
    test modules do not set their own thread count, so this setting is the one that runs."""
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(n)
