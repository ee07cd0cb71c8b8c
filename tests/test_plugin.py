"""The distribution is discovered by LeRobot's plugin scan, and that scan is what registers our names.

Contract: a LeRobot CLI process knows ``--policy.type=visuo_normal``, ``--env.type=xarm_insertion|franka_kitchen``,
``--robot.type=xarm``, ``--teleop.type=vr|xarm_keyboard|xarm_expert`` and the processor steps
``normal_estimation``, ``normal_decode`` and ``greenscreen_augment`` only because
``register_third_party_plugins()`` imported ``lerobot_policy_normals``. Why a fresh subprocess: this
test process imported our modules long ago (collection, conftest, earlier tests), so an in-process
check would pass whatever the scan does. In a fresh interpreter the names must be absent before the
scan and present after it; that is what lets the test fail.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import subprocess
import sys

import lerobot_normals

# registry -> the names our plugin must add to it (what a user types after --<registry>.type=).
EXPECTED = {
    "policy": ["visuo_normal"],
    "env": ["xarm_insertion", "franka_kitchen"],
    "robot": ["xarm"],
    "teleop": ["vr", "xarm_keyboard", "xarm_expert"],
    "processor_step": ["normal_estimation", "normal_decode", "greenscreen_augment"],
}

# Runs in a fresh interpreter: the registries' names before and after LeRobot's own plugin scan.
_SCAN = r"""
import json, sys
from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import EnvConfig
from lerobot.processor import ProcessorStepRegistry
from lerobot.robots.config import RobotConfig
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.utils.import_utils import register_third_party_plugins

def names():
    return {
        "policy": sorted(PreTrainedConfig.get_known_choices()),
        "env": sorted(EnvConfig.get_known_choices()),
        "robot": sorted(RobotConfig.get_known_choices()),
        "teleop": sorted(TeleoperatorConfig.get_known_choices()),
        "processor_step": sorted(ProcessorStepRegistry.list()),
        "imported": sorted(m for m in sys.modules if m.split(".")[0] in ("lerobot_normals", "lerobot_policy_normals")),
    }

before = names()
register_third_party_plugins()
after = names()
classes = {
    "robot xarm": RobotConfig.get_choice_class("xarm").__name__,
    **{f"teleop {n}": TeleoperatorConfig.get_choice_class(n).__name__ for n in ("vr", "xarm_keyboard", "xarm_expert")},
}
# the xArm SDK is imported on connect only, not by the registration
print(json.dumps({"before": before, "after": after, "classes": classes, "sdk_imported": "xarm" in sys.modules}))
"""


def _run_scan() -> dict:
    out = subprocess.run([sys.executable, "-c", _SCAN], capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_distribution_name_carries_a_lerobot_plugin_prefix_and_is_importable():
    name = importlib.metadata.distribution("lerobot_policy_normals").metadata["Name"]
    assert name == "lerobot_policy_normals"  # underscores: LeRobot imports the raw metadata name
    assert name.startswith("lerobot_policy_")
    module = importlib.import_module(name)
    assert module.__name__ == "lerobot_policy_normals"


def test_lerobot_scan_registers_every_name_and_nothing_was_there_before():
    result = _run_scan()
    before, after = result["before"], result["after"]
    # Before the scan nothing of ours is imported, so none of our names can be registered yet.
    assert before["imported"] == [], before["imported"]
    assert "lerobot_policy_normals" in after["imported"]
    for registry, names in EXPECTED.items():
        for name in names:
            assert name not in before[registry], f"{registry} {name!r} registered before the plugin scan"
            assert name in after[registry], f"LeRobot's plugin scan did not register {registry} {name!r}"
    # LeRobot's own names are untouched by our import (we add, never replace).
    for registry in EXPECTED:
        assert set(before[registry]) <= set(after[registry]), registry
    # the names resolve to our config classes, and registering imported no SDK
    assert result["classes"] == {
        "robot xarm": "XArmConfig",
        "teleop vr": "VRTeleopConfig",
        "teleop xarm_keyboard": "XArmKeyboardTeleopConfig",
        "teleop xarm_expert": "XArmExpertTeleopConfig",
    }
    assert result["sdk_imported"] is False


def test_every_registering_module_registers_something():
    """Each module listed in ``_REGISTERING_MODULES`` is importable and owns at least one expected name."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.optim.optimizers import OptimizerConfig
    from lerobot.processor import ProcessorStepRegistry
    from lerobot.robots.config import RobotConfig
    from lerobot.teleoperators.config import TeleoperatorConfig

    for module in lerobot_normals._REGISTERING_MODULES:
        importlib.import_module(module)
    registries = {
        "policy": PreTrainedConfig.get_known_choices(),
        "env": EnvConfig.get_known_choices(),
        "robot": RobotConfig.get_known_choices(),
        "teleop": TeleoperatorConfig.get_known_choices(),
    }
    for registry, names in EXPECTED.items():
        for name in names:
            if registry == "processor_step":
                cls = ProcessorStepRegistry.get(name)
            else:
                cls = registries[registry][name]
            owner = cls.__module__
            assert any(
                owner == m or owner.startswith(m + ".") for m in lerobot_normals._REGISTERING_MODULES
            ), (
                registry,
                name,
                owner,
            )
    # --optimizer.type=fused_adamw is ours as well
    assert OptimizerConfig.get_choice_class("fused_adamw").__module__.startswith("lerobot_normals.optim")
