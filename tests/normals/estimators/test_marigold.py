"""Marigold backend on a tiny random-weight diffusers pipeline (``tiny_marigold_dir``, tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

pytest.importorskip("diffusers")
pytest.importorskip("transformers")

from lerobot_normals.normals import make_estimator  # noqa: E402


def test_marigold_converts_opengl_to_canonical(tiny_marigold_dir: Path) -> None:
    from diffusers import MarigoldNormalsPipeline

    rgb = torch.rand(3, 3, 24, 40)
    est = make_estimator("marigold", model_id=str(tiny_marigold_dir), device="cpu", seed=7, batch_size=2)
    normals, valid = est(rgb)
    assert normals.shape == (3, 3, 24, 40) and valid.shape == (3, 1, 24, 40)
    assert valid.all()
    torch.testing.assert_close(normals.norm(dim=1), torch.ones(3, 24, 40), atol=1e-5, rtol=0)

    # the pipeline used directly, same weights and seed, gives OpenGL (x right, y up, z to viewer)
    pipe = MarigoldNormalsPipeline.from_pretrained(str(tiny_marigold_dir))
    pipe.set_progress_bar_config(disable=True)
    raw = pipe(rgb, output_type="pt", batch_size=2, generator=torch.Generator().manual_seed(7)).prediction
    torch.testing.assert_close(normals[:, 0], raw[:, 0], atol=1e-5, rtol=0)
    torch.testing.assert_close(normals[:, 1], -raw[:, 1], atol=1e-5, rtol=0)
    torch.testing.assert_close(normals[:, 2], -raw[:, 2], atol=1e-5, rtol=0)


def test_marigold_seed_makes_it_deterministic(tiny_marigold_dir: Path) -> None:
    rgb = torch.rand(1, 3, 16, 16)
    est = make_estimator("marigold", model_id=str(tiny_marigold_dir), device="cpu", seed=3)
    a, _ = est(rgb)
    b, _ = est(rgb)
    torch.testing.assert_close(a, b)


def test_marigold_offline_gives_one_clear_error(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    est = make_estimator("marigold", model_id="prs-eth/marigold-normals-v1-1", device="cpu")
    with pytest.raises(RuntimeError, match=r"(?s)prs-eth/marigold-normals-v1-1.*huggingface-cli download"):
        est(torch.rand(1, 3, 16, 16))


def test_load_builds_the_pipeline_now_and_offline_raises_the_download_error(tiny_marigold_dir: Path) -> None:
    from lerobot_normals.normals.estimators import WeightsDownloadError

    est = make_estimator("marigold", model_id=str(tiny_marigold_dir), device="cpu")
    assert est._pipe is None
    assert est.load() is est and est._pipe is not None
    offline = make_estimator("marigold", model_id="prs-eth/marigold-normals-v1-1", device="cpu")
    with pytest.raises(
        WeightsDownloadError, match=r"(?s)prs-eth/marigold-normals-v1-1.*huggingface-cli download"
    ):
        offline.load()
