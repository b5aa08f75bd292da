"""Fixtures of the pose-network tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _few_threads():
    """Two torch threads in every test: CI machines share their cores, and more threads than
    cores slow small ops down many times over."""
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(n)
