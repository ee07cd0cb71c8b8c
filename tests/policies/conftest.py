"""Fixtures of the visuo_normal policy tests: one torch thread, a tiny dataset (tests.policies.synthetic_data)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.policies.synthetic_data import make_dataset


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One intra-op thread for these tests: on a shared 2-core machine two OpenMP threads spin-wait on
    each other and small ops (AdamW on the head) run ~20x slower. Restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_dataset_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("vn_data") / "tiny"
    make_dataset(root)
    return root


@pytest.fixture(scope="session")
def tiny_dataset(tiny_dataset_root: Path):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset("local/visuo_normal_test", root=tiny_dataset_root)
