"""The distribution is discovered by LeRobot's plugin scan and registers our modules."""

from __future__ import annotations

import importlib
import importlib.metadata

import lerobot_normals


def test_distribution_name_carries_a_lerobot_plugin_prefix_and_is_importable():
    name = importlib.metadata.distribution("lerobot_policy_normals").metadata["Name"]
    assert name == "lerobot_policy_normals"  # underscores: LeRobot imports the raw metadata name
    assert name.startswith("lerobot_policy_")
    module = importlib.import_module(name)
    assert module.__name__ == "lerobot_policy_normals"


def test_lerobot_scan_imports_us():
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    import sys

    assert "lerobot_policy_normals" in sys.modules


def test_every_registering_module_exists():
    for module in lerobot_normals._REGISTERING_MODULES:
        importlib.import_module(module)
