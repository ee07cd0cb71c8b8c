"""Golden outputs of ``visuo_normal``: a refactor that changes what the policy computes fails here, loudly.

For each fusion (rgb, normal, early, late) a policy is built with a fixed seed (random ResNet-18s, a
small head) on fixed 32x32 inputs, and two things are compared with the values stored in
``visuo_normal_golden.json`` next to this file:

* ``predict_action_chunk`` in eval mode: the first 8 action values, and checksums of the whole
  (2, 10, 7) chunk (its sum, sum of absolute values, and a position-weighted sum, so a permutation or
  a change far into the chunk shows too);
* one training-mode ``forward`` (dropout on, seeded; the frame ``index`` given, so the feature cache
  path lerobot-train takes runs): its loss.

Tolerance: on one machine CPU float32 is bitwise deterministic (one thread, same seeds). Across
machines the BLAS / oneDNN kernels may sum in another order or with other vector widths, which moves
float32 results by a few ulp per reduction, about 1e-7 relative, up to ~1e-6 after the ResNet's and
the head's dozens of chained reductions (measured here: one thread against two, whose convolutions
sum in another order, differ by at most 1.2e-7 on chunks of size 0.3). The stored values are rounded
to 6 significant digits (up to 5e-7 relative). ``RTOL = 1e-5`` covers both with a 10x margin, and
``ATOL = 1e-6`` keeps values near 0 (where relative error means nothing) from failing on noise; a
real change of behaviour (another init, layer order, normalisation) moves these outputs by 1e-3 or
more: ``pos_embed``'s init std 0.02 -> 0.021 moves the first actions by up to 1.5e-3 and fails every
fusion.

Regenerate (only after a change of behaviour you mean, and say so in the commit)::

    PYTHONPATH=. HF_HUB_OFFLINE=1 python tests/policies/test_visuo_normal_golden.py --regen

which calls :func:`regen`; pytest never does.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

import lerobot_policy_normals  # noqa: F401  (registers visuo_normal like the CLIs do)
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy

GOLDEN = Path(__file__).with_name("visuo_normal_golden.json")
FUSIONS = ("rgb", "normal", "early", "late")
SIZE = 32
BATCH = 2
HEAD = {
    "dim_model": 32,
    "n_heads": 2,
    "n_layers": 1,
    "dim_feedforward": 64,
    "action_head_hidden_dim": 32,
    "late_fusion_hidden_dim": 64,
    "dropout": 0.1,
}
RTOL = 1e-5
ATOL = 1e-6
DIGITS = 6  # significant digits stored


def _policy(fusion: str) -> VisuoNormalPolicy:
    cfg = VisuoNormalConfig(device="cpu", push_to_hub=False, fusion=fusion, encoder_init="random", **HEAD)
    cfg.input_features = {
        "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.normal": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    torch.manual_seed(0)
    return VisuoNormalPolicy(cfg)


def _batch() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    normals = torch.nn.functional.normalize(torch.randn(BATCH, 3, SIZE, SIZE, generator=g), dim=1)
    return {
        "observation.images.wrist": torch.rand(BATCH, 3, SIZE, SIZE, generator=g),
        "observation.normal": normals,
        "observation.state": torch.randn(BATCH, 7, generator=g),
        "action": torch.randn(BATCH, 10, 7, generator=g),
        "index": torch.arange(BATCH),
    }


def _round(x: float) -> float:
    return float(f"{x:.{DIGITS}g}")


def _summary(fusion: str) -> dict[str, object]:
    """What is stored for ``fusion``: the chunk's shape, first 8 values, checksums, the training loss."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one reduction order (the test suite runs on one thread too)
    try:
        policy = _policy(fusion)
        batch = _batch()
        policy.eval()
        chunk = policy.predict_action_chunk(batch).double()
        policy.train()
        torch.manual_seed(2)  # the dropout masks
        loss, _ = policy.forward(batch)
    finally:
        torch.set_num_threads(threads)
    flat = chunk.flatten()
    weights = torch.arange(1, flat.numel() + 1, dtype=torch.float64) / flat.numel()
    return {
        "shape": list(chunk.shape),
        "first_actions": [_round(v) for v in flat[:8].tolist()],
        "chunk_sum": _round(float(flat.sum())),
        "chunk_abs_sum": _round(float(flat.abs().sum())),
        "chunk_weighted_sum": _round(float((flat * weights).sum())),
        "train_loss": _round(loss.item()),
    }


def regen(path: Path = GOLDEN) -> None:
    """Write the golden values of every fusion to ``path`` (run by hand, see the module docstring)."""
    golden = {
        "about": "tests/policies/test_visuo_normal_golden.py; regenerate with its --regen",
        "torch": torch.__version__,
        "fusions": {fusion: _summary(fusion) for fusion in FUSIONS},
    }
    path.write_text(json.dumps(golden, indent=2) + "\n")


def _values(value: float | list[float]) -> list[float]:
    return value if isinstance(value, list) else [value]


def _close(actual: float, expected: float) -> bool:
    return math.isclose(actual, expected, rel_tol=RTOL, abs_tol=ATOL)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_outputs_match_the_stored_golden_values(fusion: str) -> None:
    if not GOLDEN.is_file():
        pytest.fail(f"{GOLDEN} is missing; create it with `python {Path(__file__).name} --regen`")
    expected = json.loads(GOLDEN.read_text())["fusions"][fusion]
    actual = _summary(fusion)
    assert actual["shape"] == expected["shape"] == [BATCH, 10, 7]
    wrong = [
        f"{key}: got {actual[key]}, stored {expected[key]}"
        for key in ("first_actions", "chunk_sum", "chunk_abs_sum", "chunk_weighted_sum", "train_loss")
        if not all(_close(a, e) for a, e in zip(_values(actual[key]), _values(expected[key]), strict=True))
    ]
    assert not wrong, (
        f"visuo_normal fusion={fusion} computes something else than the stored golden values "
        f"(rtol {RTOL}, atol {ATOL}): " + "; ".join(wrong) + ". If the change is intended, regenerate "
        "with `python tests/policies/test_visuo_normal_golden.py --regen` and say why in the commit."
    )


def test_the_golden_values_tell_the_fusions_apart() -> None:
    """Four different policies give four different chunks: the file is not one fusion's values four times."""
    stored = json.loads(GOLDEN.read_text())["fusions"]
    sums = [stored[f]["chunk_sum"] for f in FUSIONS]
    assert all(not _close(a, b) for i, a in enumerate(sums) for b in sums[i + 1 :])


if __name__ == "__main__":
    if sys.argv[1:] != ["--regen"]:
        raise SystemExit(f"usage: python {sys.argv[0]} --regen  (rewrites {GOLDEN.name})")
    regen()
    print(f"wrote {GOLDEN}")
