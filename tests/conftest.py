"""Shared test settings (headless MuJoCo, offline hub, opt-in slow tests) and shared fixtures.

Learned RGB estimators without downloads, behind their real interfaces (``make_estimator``):

* ``tiny_marigold_dir``: a tiny random-weight ``diffusers.MarigoldNormalsPipeline`` saved to disk
  (``make_estimator("marigold", model_id=<dir>)``), milliseconds a frame;
* ``tiny_dsine_hub_dir``: a tiny torch.hub repo whose ``DSINE`` entry point mimics DSINE's interface
  and quirks (``make_estimator("dsine", repo=<dir>, source="local")``); its normals are the viewing rays.

They live here, not beside the estimator tests, because the policy, CLI, annotate and pretrain tests
run the learned-estimator path end to end with them too.
"""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
# One OpenMP/MKL thread in this process (torch reads these when it is first imported, after this file) and
# in every subprocess a test starts (lerobot-train, lerobot-eval, the study's workers inherit os.environ).
# Why: the suite's tensors are tiny, so a second intra-op thread buys nothing, and on a loaded 2-core
# machine (other jobs, or the other pytest-xdist worker) OpenMP threads spin-wait on each other: a quick
# study training cell took 103 s with the default 2 threads and 65 s with 1 (same load, 2026-12-17).
# Tests about threading set their thread count themselves.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import pytest  # noqa: E402

#: The longest test modules, longest first (seconds in a serial run on the loaded 2-core VM, 2026-12-17).
#: Under pytest-xdist (`make test`: two workers, one module at a time each) they are handed out before
#: the rest: a long module started last would leave the other worker idle until it ends, and the quick
#: study alone is almost a third of the suite. Only the order changes; a module missing here runs later.
LONGEST_MODULES = (
    "tests/study/test_study_quick.py",  # 208
    "tests/policies/test_visuo_normal_learned_cli.py",  # 71
    "tests/envs/test_franka_kitchen.py",  # 74 (one run, not the suite's serial pass)
    "tests/policies/test_visuo_normal_cli.py",  # 46
    "tests/policies/test_visuo_normal_policy.py",  # 40
    "tests/scripts/test_annotate.py",  # 35
    "tests/ssl/test_pretrain.py",  # 34
    "tests/scripts/test_annotate_normal_images.py",  # 32
    "tests/robots/test_xarm_rollout.py",  # 28
    "tests/robots/test_xarm_robot_sim.py",  # 24
    "tests/test_transform.py",  # 21
    "tests/policies/test_visuo_normal_live_estimators.py",  # 20
    "tests/test_plugin.py",  # 18
    "tests/envs/test_xarm_sim.py",  # 17
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: every worker sorts the same way
        rank = {path: i for i, path in enumerate(LONGEST_MODULES)}
        items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))  # stable
    if os.environ.get("RUN_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow test: run with RUN_SLOW=1 (make test-slow)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def build_tiny_marigold(root: Path) -> Path:
    """Save a tiny random-weight Marigold normals pipeline under ``root`` and return its directory.

    Seeded, so every build holds the same weights; 2 denoising steps and a 32 px processing resolution by
    default. Needs the ``marigold`` extra (diffusers, transformers).
    """
    import torch
    from diffusers import AutoencoderKL, DDIMScheduler, MarigoldNormalsPipeline, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    root.mkdir(parents=True, exist_ok=True)
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1, "a</w>": 2, "a": 3}
    (root / "vocab.json").write_text(json.dumps(vocab))
    (root / "merges.txt").write_text("#version: 0.2\n")
    tokenizer = CLIPTokenizer(str(root / "vocab.json"), str(root / "merges.txt"), model_max_length=8)
    torch.manual_seed(0)
    text_encoder = CLIPTextModel(
        CLIPTextConfig(
            vocab_size=len(vocab),
            hidden_size=16,
            intermediate_size=16,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=8,
            projection_dim=16,
            bos_token_id=0,
            eos_token_id=1,
            pad_token_id=1,
        )
    )
    unet = UNet2DConditionModel(
        sample_size=8,
        in_channels=8,
        out_channels=4,
        layers_per_block=1,
        block_out_channels=(8, 16),
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=16,
        attention_head_dim=2,
        norm_num_groups=4,
    )
    vae = AutoencoderKL(
        in_channels=3,
        out_channels=3,
        latent_channels=4,
        block_out_channels=(8, 16),
        down_block_types=("DownEncoderBlock2D",) * 2,
        up_block_types=("UpDecoderBlock2D",) * 2,
        layers_per_block=1,
        norm_num_groups=4,
        sample_size=16,
    )
    scheduler = DDIMScheduler(
        prediction_type="v_prediction",
        timestep_spacing="trailing",
        beta_schedule="scaled_linear",
        beta_start=0.00085,
        beta_end=0.012,
        clip_sample=False,
        set_alpha_to_one=False,
    )
    pipe = MarigoldNormalsPipeline(
        unet=unet,
        vae=vae,
        scheduler=scheduler,
        text_encoder=text_encoder,
        tokenizer=tokenizer,
        prediction_type="normals",
        default_denoising_steps=2,
        default_processing_resolution=32,
    )
    out = root / "pipeline"
    pipe.save_pretrained(out)
    return out


@pytest.fixture(scope="session")
def tiny_marigold_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Directory of a tiny random-weight Marigold normals pipeline (see ``build_tiny_marigold``)."""
    pytest.importorskip("diffusers")
    pytest.importorskip("transformers")
    return build_tiny_marigold(tmp_path_factory.mktemp("marigold"))


@pytest.fixture(scope="session")
def tiny_marigold_options(tiny_marigold_dir: Path) -> dict:
    """Options of the tiny Marigold estimator for fast tests: CPU, seeded noise, one denoising step."""
    return {"model_id": str(tiny_marigold_dir), "device": "cpu", "seed": 0, "num_inference_steps": 1}


TINY_DSINE_HUBCONF = textwrap.dedent(
    """
    import urllib.request
    import torch
    import torch.nn as nn

    dependencies = ["torch"]


    class TinyDSINE(nn.Module):
        def __init__(self):
            super().__init__()
            self.kappa = nn.Conv2d(3, 1, 3, padding=1)  # random weights: the uncertainty channel
            ys, xs = torch.meshgrid(torch.arange(256.0), torch.arange(256.0), indexing="ij")
            self.pixel_coords = torch.stack([xs + 0.5, ys + 0.5, torch.ones_like(xs)]).unsqueeze(0)
            self.last_input = None

        def forward(self, img, intrins=None):
            b, _, h, w = img.shape
            assert h % 32 == 0 and w % 32 == 0, "DSINE needs multiples of 32"
            assert img.device == self.pixel_coords.device
            self.last_input = img.detach().clone()
            intrins[:, 0, 2] += 0.5  # in place, as DSINE does
            intrins[:, 1, 2] += 0.5
            fx, fy = intrins[:, 0, 0].view(b, 1, 1), intrins[:, 1, 1].view(b, 1, 1)
            cx, cy = intrins[:, 0, 2].view(b, 1, 1), intrins[:, 1, 2].view(b, 1, 1)
            pc = self.pixel_coords[0, :, :h, :w]
            ray = torch.stack([(pc[0] - cx) / fx, (pc[1] - cy) / fy, torch.ones(b, h, w, device=img.device)], 1)
            lub = ray / ray.norm(dim=1, keepdim=True)  # DSINE's camera-facing normal in LUB is +ray
            out = torch.cat([lub, self.kappa(img)], 1)
            return [out * 0.5, out]


    class Predictor:
        def __init__(self, model):
            self.device = torch.device("cuda")
            self.model = model


    def DSINE(local_file_path=None, fail_download=False):
        if fail_download:  # what the real entry point does when the weights are not cached and there is no network
            torch.hub.load_state_dict_from_url("http://127.0.0.1:9/dsine.pt", file_name="dsine.pt")
        model = TinyDSINE().eval()
        model = model.to(torch.device("cuda"))
        model.pixel_coords = model.pixel_coords.to(torch.device("cuda"))
        return Predictor(model)
    """
)


@pytest.fixture(scope="session")
def tiny_dsine_hub_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A local torch.hub repo holding ``TINY_DSINE_HUBCONF``.

    ``make_estimator("dsine", repo=str(dir), source="local")`` loads it through the real torch.hub path.
    """
    root = tmp_path_factory.mktemp("dsine_hub")
    (root / "hubconf.py").write_text(TINY_DSINE_HUBCONF)
    return root


@pytest.fixture(scope="session")
def tiny_dsine_options(tiny_dsine_hub_dir: Path) -> dict:
    """Options of the tiny DSINE estimator: the local hub repo, on the CPU."""
    return {"repo": str(tiny_dsine_hub_dir), "source": "local", "device": "cpu"}
