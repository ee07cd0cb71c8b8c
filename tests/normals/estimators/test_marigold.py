"""Marigold backend on a tiny random-weight diffusers pipeline assembled here (no download)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

pytest.importorskip("diffusers")
pytest.importorskip("transformers")

from lerobot_normals.normals import make_estimator  # noqa: E402


@pytest.fixture(scope="module")
def tiny_pipeline_dir(tmp_path_factory) -> Path:
    from diffusers import AutoencoderKL, DDIMScheduler, MarigoldNormalsPipeline, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    root = tmp_path_factory.mktemp("marigold")
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1, "a</w>": 2, "a": 3}
    (root / "vocab.json").write_text(json.dumps(vocab))
    (root / "merges.txt").write_text("#version: 0.2\n")
    tokenizer = CLIPTokenizer(str(root / "vocab.json"), str(root / "merges.txt"), model_max_length=8)
    torch.manual_seed(0)
    text_encoder = CLIPTextModel(CLIPTextConfig(
        vocab_size=len(vocab), hidden_size=16, intermediate_size=16, num_hidden_layers=1, num_attention_heads=2,
        max_position_embeddings=8, projection_dim=16, bos_token_id=0, eos_token_id=1, pad_token_id=1))
    unet = UNet2DConditionModel(
        sample_size=8, in_channels=8, out_channels=4, layers_per_block=1, block_out_channels=(8, 16),
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"), up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=16, attention_head_dim=2, norm_num_groups=4)
    vae = AutoencoderKL(
        in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(8, 16),
        down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2,
        layers_per_block=1, norm_num_groups=4, sample_size=16)
    scheduler = DDIMScheduler(prediction_type="v_prediction", timestep_spacing="trailing", beta_schedule="scaled_linear",
                              beta_start=0.00085, beta_end=0.012, clip_sample=False, set_alpha_to_one=False)
    pipe = MarigoldNormalsPipeline(unet=unet, vae=vae, scheduler=scheduler, text_encoder=text_encoder, tokenizer=tokenizer,
                                   prediction_type="normals", default_denoising_steps=2, default_processing_resolution=32)
    out = root / "pipeline"
    pipe.save_pretrained(out)
    return out


def test_marigold_converts_opengl_to_canonical(tiny_pipeline_dir: Path) -> None:
    from diffusers import MarigoldNormalsPipeline

    rgb = torch.rand(3, 3, 24, 40)
    est = make_estimator("marigold", model_id=str(tiny_pipeline_dir), device="cpu", seed=7, batch_size=2)
    normals, valid = est(rgb)
    assert normals.shape == (3, 3, 24, 40) and valid.shape == (3, 1, 24, 40)
    assert valid.all()
    torch.testing.assert_close(normals.norm(dim=1), torch.ones(3, 24, 40), atol=1e-5, rtol=0)

    # the pipeline used directly, same weights and seed, gives OpenGL (x right, y up, z to viewer)
    pipe = MarigoldNormalsPipeline.from_pretrained(str(tiny_pipeline_dir))
    pipe.set_progress_bar_config(disable=True)
    raw = pipe(rgb, output_type="pt", batch_size=2, generator=torch.Generator().manual_seed(7)).prediction
    torch.testing.assert_close(normals[:, 0], raw[:, 0], atol=1e-5, rtol=0)
    torch.testing.assert_close(normals[:, 1], -raw[:, 1], atol=1e-5, rtol=0)
    torch.testing.assert_close(normals[:, 2], -raw[:, 2], atol=1e-5, rtol=0)


def test_marigold_seed_makes_it_deterministic(tiny_pipeline_dir: Path) -> None:
    rgb = torch.rand(1, 3, 16, 16)
    est = make_estimator("marigold", model_id=str(tiny_pipeline_dir), device="cpu", seed=3)
    a, _ = est(rgb)
    b, _ = est(rgb)
    torch.testing.assert_close(a, b)


def test_marigold_offline_gives_one_clear_error(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    est = make_estimator("marigold", model_id="prs-eth/marigold-normals-v1-1", device="cpu")
    with pytest.raises(RuntimeError, match=r"(?s)prs-eth/marigold-normals-v1-1.*huggingface-cli download"):
        est(torch.rand(1, 3, 16, 16))
