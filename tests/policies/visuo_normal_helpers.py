"""Build a visuo_normal policy the way lerobot-train does, and train it for a few steps."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.configs import FeatureType
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

# A small head keeps the suite fast on 2 shared cores; the encoders are the real ResNet-18s.
SMALL_HEAD = {
    "dim_model": 64,
    "n_heads": 4,
    "n_layers": 2,
    "dim_feedforward": 128,
    "action_head_hidden_dim": 128,
    "late_fusion_hidden_dim": 256,
}

_ITEMS: dict[tuple, list] = {}


def build(dataset, **overrides: Any):
    """(policy, preprocessor, postprocessor) from a dataset, via LeRobot's factories."""
    kwargs = {"device": "cpu", "push_to_hub": False, "dropout": 0.0, **SMALL_HEAD, **overrides}
    cfg = VisuoNormalConfig(**kwargs)
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    return policy, pre, post


def with_deltas(dataset, cfg: VisuoNormalConfig):
    """Reopen ``dataset`` with the delta timestamps lerobot-train would ask for."""
    from lerobot.datasets import LeRobotDataset

    fps = dataset.meta.fps
    deltas = {"action": [i / fps for i in cfg.action_delta_indices]}
    if cfg.observation_delta_indices is not None:
        feats = dataset_to_policy_features(dataset.meta.features)
        for key, ft in feats.items():
            if key.startswith("observation.") and ft.type is not FeatureType.ACTION:
                deltas[key] = [i / fps for i in cfg.observation_delta_indices]
    return LeRobotDataset(dataset.repo_id, root=dataset.root, delta_timestamps=deltas)


def train(
    policy, pre, dataset, steps: int, *, batch_size: int = 8, lr: float = 1e-3, seed: int = 0
) -> list[float]:
    """Plain training loop (AdamW on get_optim_params) over in-memory frames; returns the loss per step.

    Frames are read once per (dataset, config) so the loop measures the policy, not PNG decoding.
    """
    torch.manual_seed(seed)
    cfg = policy.config  # the frames read depend on the delta indices (the head's too: vqbet's actions)
    key = (str(dataset.root), tuple(cfg.action_delta_indices), tuple(cfg.observation_delta_indices or ()))
    if key not in _ITEMS:
        ds = with_deltas(dataset, policy.config)
        _ITEMS[key] = [ds[i] for i in range(len(ds))]
    items = _ITEMS[key]
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=lr)
    policy.train()
    losses: list[float] = []
    while len(losses) < steps:
        order = torch.randperm(len(items)).tolist()
        for start in range(0, len(order), batch_size):
            batch = torch.utils.data.default_collate([items[i] for i in order[start : start + batch_size]])
            loss, info = policy.forward(pre(batch))
            assert all(isinstance(v, float) for v in info.values()), info
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            if len(losses) >= steps:
                break
    return losses


def first_frames(dataset, n: int = 2) -> dict[str, Any]:
    """A collated batch of the first ``n`` frames (observations only, as at inference)."""
    items = [dataset[i] for i in range(n)]
    batch = torch.utils.data.default_collate(items)
    return {k: v for k, v in batch.items() if k.startswith("observation.") or k == "task"}
