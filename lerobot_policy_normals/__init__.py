"""LeRobot plugin entry point.

LeRobot's CLIs import every installed distribution whose name starts with ``lerobot_policy_``;
this module exists only so that import registers the whole of ``lerobot_normals``
(policy, env, robot, teleoperator and processor steps).
"""

import lerobot_normals  # noqa: F401  (import registers everything)
from lerobot_normals import register_all

register_all()
