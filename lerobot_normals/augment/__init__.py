"""Green-screen background augmentation: the RGB background is replaced, normals and depth are not.

- :mod:`.keying`: chroma keyer (default: key estimated per frame, luminance-normalised CbCr distance,
  for real unevenly lit screens; ``ChromaKeyConfig.studio()``: the fixed-key keyer; soft tolerances,
  morphology, feather, spill clamp).
- :mod:`.backgrounds`: registry of background sources (procedural textures, a folder of images).
- :mod:`.compose`: mask sources (``chroma``, ``given``) and :class:`GreenScreenAugmenter`.
- :mod:`.processor`: the ``greenscreen_augment`` ProcessorStep (training only) and the
  ``GreenScreen`` dataset image transform.
- :mod:`.scene`: a MuJoCo green-screen scene with a known background mask (tests, figure, benchmark).
- :mod:`.realscreen`: procedural frames of a physical screen with a known mask (tests, benchmark).
- :mod:`.preview`: a contact sheet (frame, matte, new background) of a dataset's keying
  (``lerobot-normals augment --preview=N``).

Importing this package does not import MuJoCo or LeRobot; the submodules that need them do.
"""

from lerobot_normals.augment.backgrounds import (
    BACKGROUND_SOURCES,
    PROCEDURAL_FAMILIES,
    BackgroundSource,
    make_background_source,
    register_background,
)
from lerobot_normals.augment.compose import (
    MASK_SOURCES,
    AugmentResult,
    GreenScreenAugmenter,
    MaskSource,
    as_background_mask,
    make_mask_source,
    register_mask_source,
)
from lerobot_normals.augment.keying import ChromaKeyConfig, ChromaKeyer

__all__ = [
    "BACKGROUND_SOURCES",
    "MASK_SOURCES",
    "PROCEDURAL_FAMILIES",
    "AugmentResult",
    "BackgroundSource",
    "ChromaKeyConfig",
    "ChromaKeyer",
    "GreenScreenAugmenter",
    "MaskSource",
    "as_background_mask",
    "make_background_source",
    "make_mask_source",
    "register_background",
    "register_mask_source",
]
