"""Fixtures of the SSL tests: the policy tests' tiny synthetic datasets (RGB, stored normals, depth)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch


def _policy_data_module():
    path = Path(__file__).resolve().parents[1] / "policies" / "conftest.py"
    spec = importlib.util.spec_from_file_location("visuo_normal_test_data", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def make_dataset():
    """``make_dataset(root, **options)`` of tests/policies/conftest.py."""
    return _policy_data_module().make_dataset


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One intra-op thread (two OpenMP threads spin-wait on each other on a shared 2-core machine)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
