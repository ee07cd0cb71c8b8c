"""Optimizer configs for LeRobot's ``--optimizer.type`` registry."""

from lerobot_normals.optim.fused_adamw import FusedAdamWConfig

__all__ = ["FusedAdamWConfig"]
