"""Self-supervised pretraining of the ``visuo_normal`` encoders (``lerobot-normals pretrain``).

* :mod:`.views`: random views; spatial only for normals (a flip negates n_x) plus the paper's blur, colour
  too for RGB;
* :mod:`.methods`: the methods behind a registry (``byol``, ``dynamo``), each around one ResNet-18;
* :mod:`.frames`: a dataset camera's frames held in memory (normals stored or estimated), sampled
  singly or in windows of consecutive frames;
* :mod:`.pretrain`: the resumable loop that exports ``encoder.safetensors`` for ``--policy.encoder_init=path``.
"""

from lerobot_normals.ssl.frames import FrameSet, load_frames
from lerobot_normals.ssl.methods import (
    BYOL,
    SSL_METHODS,
    DynaMo,
    SSLMethod,
    make_ssl_method,
    register_ssl_method,
    target_ema,
)
from lerobot_normals.ssl.pretrain import ENCODER_FILE, PretrainSettings, pretrain, read_encoder_metadata
from lerobot_normals.ssl.views import MODALITIES, NormalBlur, ViewAugmentation, flip_horizontal

__all__ = [
    "BYOL",
    "DynaMo",
    "ENCODER_FILE",
    "FrameSet",
    "MODALITIES",
    "NormalBlur",
    "PretrainSettings",
    "SSLMethod",
    "SSL_METHODS",
    "ViewAugmentation",
    "flip_horizontal",
    "load_frames",
    "make_ssl_method",
    "pretrain",
    "read_encoder_metadata",
    "register_ssl_method",
    "target_ema",
]
