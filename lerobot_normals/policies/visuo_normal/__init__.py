"""The visuo-normal policy: ResNet-18 encoders over RGB and/or surface normals, fused (rgb | normal |
early | late), feeding an action head: a BAKU-style transformer that predicts action chunks, or LeRobot's
VQ-BeT head (``--policy.head=vqbet``).

Importing this package registers ``--policy.type=visuo_normal``; the modeling and processor modules
are imported lazily (LeRobot finds them by naming convention).
"""

from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

__all__ = ["VisuoNormalConfig", "VisuoNormalPolicy", "make_visuo_normal_pre_post_processors"]


def __getattr__(name: str):
    # Lazy so that registering the config does not import torchvision models.
    if name == "VisuoNormalPolicy":
        from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy

        return VisuoNormalPolicy
    if name == "make_visuo_normal_pre_post_processors":
        from lerobot_normals.policies.visuo_normal.processor_visuo_normal import (
            make_visuo_normal_pre_post_processors,
        )

        return make_visuo_normal_pre_post_processors
    raise AttributeError(name)
