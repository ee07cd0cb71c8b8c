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

Why a patch and not a flag: LeRobot offers no hook for it, and ``lerobot-train`` builds the dataset
itself. Why opt-in: importing the plugin (which every LeRobot CLI does) must not change LeRobot. The
study's training worker applies it; a user's own script calls :func:`fast_delta_queries` before
``lerobot_train.main()``. If LeRobot's reader no longer has the method, the patch says so and does
nothing.
"""

from __future__ import annotations

import logging
from typing import Any

__all__ = ["fast_delta_queries"]

logger = logging.getLogger(__name__)

_PATCHED = "_lerobot_normals_fast_delta_queries"


def fast_delta_queries() -> bool:
    """Make delta-timestamp queries decode only the queried column; idempotent. Returns whether it is on."""
    import torch

    try:
        from lerobot.datasets.dataset_reader import DatasetReader
    except ImportError:  # another LeRobot layout: nothing to patch
        logger.warning("fast_delta_queries: lerobot.datasets.dataset_reader not found; left as it is")
        return False
    original = getattr(DatasetReader, "_query_hf_dataset", None)
    if original is None:
        logger.warning("fast_delta_queries: DatasetReader._query_hf_dataset not found; left as it is")
        return False
    if getattr(original, _PATCHED, False):
        return True

    def _query_hf_dataset(self: Any, query_indices: dict[str, list[int]]) -> dict:
        """LeRobot's query (video keys skipped, relative indices mapped), on column-only views."""
        views = self.__dict__.setdefault("_lerobot_normals_column_views", {})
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

    setattr(_query_hf_dataset, _PATCHED, True)
    _query_hf_dataset.__wrapped__ = original
    DatasetReader._query_hf_dataset = _query_hf_dataset
    return True
