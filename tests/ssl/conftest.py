"""Fixtures of the SSL tests: the policy tests' tiny synthetic datasets (RGB, stored normals, depth)."""

from __future__ import annotations

import pytest
import torch

from tests.policies import synthetic_data


@pytest.fixture(scope="session")
def make_dataset():
    """``make_dataset(root, **options)`` of tests/policies/synthetic_data.py."""
    return synthetic_data.make_dataset


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One intra-op thread (two OpenMP threads spin-wait on each other on a shared 2-core machine)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
