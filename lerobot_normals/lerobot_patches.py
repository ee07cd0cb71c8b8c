"""Opt-in speed patches of LeRobot internals; each changes speed only, never a sample.

:func:`fast_delta_queries`: LeRobot 0.6.1's ``DatasetReader._query_hf_dataset`` reads the frames of a
``delta_timestamps`` window (the action chunk) as ``hf_dataset[key][indices]``. With ``datasets`` 4.x
that indexes a lazy ``Column``, which formats the *whole rows* (every PNG image and depth map in them)
and then keeps one column: a 10-action chunk decodes 30 images it throws away. On the study's 64 px
datasets (RGB, depth, normal images; measured 2026-12-17 on the shared 2-core VM, same run) one
``dataset[i]`` took 120 ms with it and 23 ms with the patch, which queries a column-only view
(``select_columns([key])``, built once per key) instead; the samples are identical, tensor for tensor
(tests/test_lerobot_patches.py). Dataloading, not the network, bounds a frozen-encoder training step on
a CPU, so this is most of a study cell's training time.

How: :class:`FastQueryDatasetReader` subclasses LeRobot's reader with that one method, and the patch
points the name ``LeRobotDataset`` constructs its reader from (``lerobot.datasets.lerobot_dataset.
DatasetReader``) at it. A subclass rather than a method swapped on LeRobot's class, because
``lerobot-train``'s DataLoader workers are *spawned*: they unpickle the dataset in a fresh interpreter,
where a swapped method would be gone, while the reader's class is pickled by name and imported there
with its method.

Why a patch and not a flag: LeRobot offers no hook for it, and ``lerobot-train`` builds the dataset
itself. Why opt-in: importing the plugin (which every LeRobot CLI does) must not change LeRobot. The
study's training worker applies it; a user's own script calls :func:`fast_delta_queries` before
``lerobot_train.main()``. If LeRobot's reader no longer has the method, the patch says so and does
nothing.
"""

from __future__ import annotations

import logging
from typing import Any

import torch
from lerobot.datasets import lerobot_dataset
from lerobot.datasets.dataset_reader import DatasetReader

__all__ = ["FastQueryDatasetReader", "fast_delta_queries"]

logger = logging.getLogger(__name__)


class FastQueryDatasetReader(DatasetReader):
    """LeRobot's reader, with delta-timestamp queries on column-only views (the same values)."""

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        """LeRobot's query (video keys skipped, relative indices mapped), on column-only views."""
        views: dict[str, Any] = self.__dict__.setdefault("_lerobot_normals_column_views", {})
        result: dict = {}
        for key, q_idx in query_indices.items():
            if key in self._meta.video_keys:
                continue
            rel = (
                q_idx
                if self._absolute_to_relative_idx is None
                else [self._absolute_to_relative_idx[idx] for idx in q_idx]
            )
            view = views.get(key)
            if view is None or view[0] is not self.hf_dataset:  # rebuilt if the reader reloads its data
                view = views[key] = (self.hf_dataset, self.hf_dataset.select_columns([key]))
            result[key] = torch.stack(view[1][rel][key])
        return result


def fast_delta_queries() -> bool:
    """Make ``LeRobotDataset`` build :class:`FastQueryDatasetReader` readers; idempotent. Returns whether on."""
    if lerobot_dataset.DatasetReader is FastQueryDatasetReader:
        return True
    if not callable(getattr(lerobot_dataset.DatasetReader, "_query_hf_dataset", None)):
        logger.warning("fast_delta_queries: LeRobot's DatasetReader has no _query_hf_dataset; left as it is")
        return False
    if lerobot_dataset.DatasetReader is not DatasetReader:
        logger.warning("fast_delta_queries: LeRobotDataset's reader is already replaced; left as it is")
        return False
    lerobot_dataset.DatasetReader = FastQueryDatasetReader
    return True
