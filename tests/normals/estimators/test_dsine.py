"""DSINE backend: the real torch.hub loading path, on the tiny random-weight hub repo of tests/conftest.py.

The tiny model (``TINY_DSINE_HUBCONF``) mimics DSINE's interface and quirks: a hubconf entry point
``DSINE(local_file_path)`` returning a predictor with ``.model``, moves to CUDA hard-coded in the entry
point, inputs that must be multiples of 32, intrinsics shifted by 0.5 *in place*, a list of refinement
outputs, a 4th (uncertainty) channel from random convolution weights, and output in DSINE's LUB
convention. Its normals are the viewing rays, so the exact canonical answer is known:
-normalize((u-cx)/fx, (v-cy)/fy, 1).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from lerobot_normals.normals import make_estimator
from lerobot_normals.normals.estimators.dsine import IMAGENET_MEAN, IMAGENET_STD, pad_to_multiple
from lerobot_normals.normals.geometry import intrinsics_from_fovy


def expected_canonical(K: torch.Tensor, h: int, w: int) -> torch.Tensor:
    v, u = torch.meshgrid(
        torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij"
    )
    ray = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)])
    return -ray / ray.norm(dim=0, keepdim=True)


def test_pad_to_multiple_is_centred() -> None:
    assert pad_to_multiple(48, 64) == (0, 0, 8, 8)
    assert pad_to_multiple(33, 70) == (13, 13, 15, 16)
    assert pad_to_multiple(64, 32) == (0, 0, 0, 0)


def test_dsine_intrinsics_padding_convention_and_batching(tiny_dsine_hub_dir: Path) -> None:
    h, w = 45, 70  # neither a multiple of 32
    est = make_estimator("dsine", repo=str(tiny_dsine_hub_dir), source="local", device="cpu", batch_size=2)
    K = torch.stack(
        [intrinsics_from_fovy(h, w, 60.0), intrinsics_from_fovy(h, w, 40.0), intrinsics_from_fovy(h, w, 75.0)]
    )
    K_before = K.clone()
    rgb = torch.rand(3, 3, h, w)
    normals, valid = est(rgb, intrinsics=K)
    assert normals.shape == (3, 3, h, w) and valid.shape == (3, 1, h, w) and valid.all()
    assert torch.equal(K, K_before), "the caller's intrinsics must not be modified"
    for i in range(3):  # per-frame intrinsics survive chunking (batch_size=2 splits 3 frames)
        torch.testing.assert_close(normals[i], expected_canonical(K[i], h, w), atol=1e-5, rtol=0)
    # camera-facing in the canonical frame
    assert (normals[:, 2] < 0).all()
    # a second call gives the same answer (no in-place drift of the intrinsics)
    again, _ = est(rgb, intrinsics=K)
    torch.testing.assert_close(again, normals)
    # the model saw the zero-padded, ImageNet-normalised image of the last chunk
    left, right, top, bottom = pad_to_multiple(h, w)
    padded = torch.nn.functional.pad(rgb[2:], (left, right, top, bottom))
    mean, std = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    torch.testing.assert_close(est.model.last_input, (padded - mean) / std)


def test_dsine_without_intrinsics_uses_the_60_degree_assumption(tiny_dsine_hub_dir: Path) -> None:
    from lerobot_normals.normals import intrinsics_from_assumed_fov

    est = make_estimator("dsine", repo=str(tiny_dsine_hub_dir), source="local", device="cpu")
    normals, _ = est(torch.rand(1, 3, 32, 40))
    torch.testing.assert_close(
        normals[0], expected_canonical(intrinsics_from_assumed_fov(32, 40), 32, 40), atol=1e-5, rtol=0
    )


def test_dsine_is_lazy_and_picklable(tiny_dsine_hub_dir: Path) -> None:
    import pickle

    est = make_estimator("dsine", repo=str(tiny_dsine_hub_dir), source="local", device="cpu")
    assert est._model is None  # nothing loaded until the first call
    est(torch.rand(1, 3, 32, 32))
    clone = pickle.loads(pickle.dumps(est))
    assert clone._model is None and est._model is not None


def test_dsine_offline_gives_one_clear_error(tiny_dsine_hub_dir: Path, monkeypatch) -> None:
    import lerobot_normals.normals.estimators.dsine as dsine_mod

    # weights download fails (connection refused), through the real hub entry point
    est = dsine_mod.DSINEEstimator(repo=str(tiny_dsine_hub_dir), source="local", device="cpu")
    monkeypatch.setattr(torch.hub, "load", _with_kwarg(torch.hub.load, fail_download=True))
    with pytest.raises(RuntimeError, match=r"(?s)could not load DSINE.*dsine\.pt.*checkpoints"):
        est(torch.rand(1, 3, 32, 32))


def test_dsine_github_repo_offline(monkeypatch, tmp_path: Path) -> None:
    # no network here: fetching the hub repo itself fails; the message says what to download and where
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    est = make_estimator("dsine", device="cpu")
    with pytest.raises(RuntimeError, match=r"(?s)hugoycj/DSINE-hub.*huggingface.co/camenduru/DSINE"):
        est(torch.rand(1, 3, 32, 32))


def test_bad_inputs_name_the_problem(tiny_dsine_hub_dir: Path) -> None:
    est = make_estimator("dsine", repo=str(tiny_dsine_hub_dir), source="local", device="cpu")
    with pytest.raises(ValueError, match=r"rgb must be a \(B, 3, H, W\)"):
        est(torch.rand(3, 32, 32))
    with pytest.raises(ValueError, match=r"intrinsics must be \(3, 3\) or \(2, 3, 3\)"):
        est(torch.rand(2, 3, 32, 32), intrinsics=torch.eye(4))
    with pytest.raises(ValueError, match="source must be 'github' or 'local'"):
        make_estimator("dsine", source="pypi")


def _with_kwarg(fn, **extra):
    def wrapper(*args, **kwargs):
        return fn(*args, **{**kwargs, **extra})

    return wrapper


def test_load_builds_the_model_now_and_offline_raises_the_download_error(
    tiny_dsine_hub_dir: Path, monkeypatch, tmp_path: Path
) -> None:
    from lerobot_normals.normals.estimators import WeightsDownloadError

    est = make_estimator("dsine", repo=str(tiny_dsine_hub_dir), source="local", device="cpu")
    assert est.load() is est and est._model is not None  # loaded before any frame
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    offline = make_estimator("dsine", device="cpu")
    message = r"(?s)could not load DSINE.*torch\.hub\.load\('hugoycj/DSINE-hub'"
    with pytest.raises(WeightsDownloadError, match=message):
        offline.load()
    assert offline._model is None
