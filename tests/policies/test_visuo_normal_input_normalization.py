"""``--policy.input_normalization``: ``paper`` is exactly the paper's per-channel (x - mean) / std inside
the encoders (RGB with ImageNet's statistics, normals on their (n + 1) / 2 encoding), ``none`` is the
identity, the mode is saved with the policy, and a pretrained encoder must have been made with the
policy's mode.

The statistics are written out here as numbers (the paper's code and torchvision), not read from
``lerobot_normals.constants``, so a typo there fails. The expected tensors are computed with the same
float32 operations as the module ((x - mean) / std, and (n + 1) / 2 first for normals), so they agree
bit for bit (``torch.equal``).
"""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature

import lerobot_policy_normals  # noqa: F401  (registers visuo_normal like the CLIs do)
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.encoders import InputNormalization, VisuoNormalEncoder
from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy

IMAGENET_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
IMAGENET_STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
NORMAL_MEAN = torch.tensor([0.4583, 0.5643, 0.8529]).view(3, 1, 1)
NORMAL_STD = torch.tensor([0.1479, 0.3041, 0.07]).view(3, 1, 1)
SIZE = 32
HEAD = {"dim_model": 32, "n_heads": 2, "n_layers": 1, "dim_feedforward": 64, "action_head_hidden_dim": 32}


def _inputs(b: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(b, 3, SIZE, SIZE, generator=g)
    normals = torch.nn.functional.normalize(torch.randn(b, 3, SIZE, SIZE, generator=g), dim=1)
    normals[:, :, :4, :4] = 0.0  # invalid pixels: 0.5 in the encoding, as the paper's encoding would read
    return rgb, normals


def _paper_rgb(rgb: torch.Tensor) -> torch.Tensor:
    return (rgb - IMAGENET_MEAN) / IMAGENET_STD


def _paper_normals(normals: torch.Tensor) -> torch.Tensor:
    return ((normals + 1.0) / 2.0 - NORMAL_MEAN) / NORMAL_STD


def test_paper_is_exactly_x_minus_mean_over_std_on_each_modality() -> None:
    rgb, normals = _inputs()
    assert torch.equal(InputNormalization("rgb", "paper")(rgb), _paper_rgb(rgb))
    assert torch.equal(InputNormalization("normal", "paper")(normals), _paper_normals(normals))
    early = InputNormalization("early", "paper")(torch.cat([rgb, normals], dim=1))
    assert early.shape[1] == 6
    assert torch.equal(early, torch.cat([_paper_rgb(rgb), _paper_normals(normals)], dim=1))
    # an invalid normal (0) is the encoding 0.5: (0.5 - mean) / std
    assert torch.equal(early[0, 3:, 0, 0], ((0.5 - NORMAL_MEAN) / NORMAL_STD).flatten())


def test_none_is_the_identity_and_adds_no_state() -> None:
    rgb, _ = _inputs()
    norm = InputNormalization("rgb", "none")
    assert norm(rgb) is rgb
    assert (
        InputNormalization("early", "paper").state_dict() == {}
    )  # non-persistent: checkpoints keep their keys
    with pytest.raises(
        ValueError, match=r"input_normalization: expected one of \('none', 'paper'\), got 'imagenet'"
    ):
        InputNormalization("rgb", "imagenet")


def _config(fusion: str, **options) -> VisuoNormalConfig:
    options = {"device": "cpu", "push_to_hub": False, "encoder_init": "random", **HEAD, **options}
    cfg = VisuoNormalConfig(fusion=fusion, **options)
    cfg.input_features = {
        "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.normal": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    return cfg


@pytest.mark.parametrize("fusion", ["rgb", "normal", "early", "late"])
def test_the_policy_s_encoders_normalise_each_trunk_s_input(fusion: str) -> None:
    rgb, normals = _inputs()
    torch.manual_seed(0)
    paper = VisuoNormalEncoder(_config(fusion, input_normalization="paper")).eval()
    torch.manual_seed(0)
    none = VisuoNormalEncoder(_config(fusion)).eval()  # the same random trunks
    with torch.no_grad():
        got = paper.encode_frozen(rgb, normals)
        raw = none.encode_frozen(rgb, normals)
        if fusion == "rgb":
            expected = paper.rgb_encoder(_paper_rgb(rgb))
            unnormalised = none.rgb_encoder(rgb)
        elif fusion == "normal":
            expected = paper.normal_encoder(_paper_normals(normals))
            unnormalised = none.normal_encoder(normals)
        elif fusion == "early":
            expected = paper.fused_encoder(torch.cat([_paper_rgb(rgb), _paper_normals(normals)], dim=1))
            unnormalised = none.fused_encoder(torch.cat([rgb, normals], dim=1))
        else:
            expected = torch.cat(
                [paper.rgb_encoder(_paper_rgb(rgb)), paper.normal_encoder(_paper_normals(normals))], dim=-1
            )
            unnormalised = torch.cat([none.rgb_encoder(rgb), none.normal_encoder(normals)], dim=-1)
    # channels-last memory format in both: the same kernels on the same inputs, so bit for bit
    assert torch.equal(got, expected) and torch.equal(raw, unnormalised)
    assert not torch.allclose(got, raw, atol=1e-3)  # the normalisation reaches the features


def test_the_mode_is_saved_with_the_policy_and_a_loaded_policy_normalises_the_same(tmp_path) -> None:
    torch.manual_seed(0)
    policy = VisuoNormalPolicy(_config("early", input_normalization="paper")).eval()
    policy.save_pretrained(tmp_path)
    loaded = VisuoNormalPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.input_normalization == "paper"
    rgb, normals = _inputs()
    batch = {
        "observation.images.wrist": rgb,
        "observation.normal": normals,
        "observation.state": torch.zeros(2, 7),
    }
    assert torch.equal(loaded.predict_action_chunk(batch), policy.predict_action_chunk(batch))


def test_refusals_name_the_option_and_the_fix() -> None:
    with pytest.raises(ValueError, match=r"input_normalization: expected one of \('none', 'paper'\)"):
        VisuoNormalConfig(input_normalization="imagenet")
    mapping = {
        "VISUAL": NormalizationMode.MEAN_STD,
        "STATE": NormalizationMode.MEAN_STD,
        "ACTION": NormalizationMode.MEAN_STD,
    }
    with pytest.raises(ValueError, match=r"would normalise it a second time; set VISUAL to IDENTITY"):
        VisuoNormalConfig(input_normalization="paper", normalization_mapping=mapping)


def test_a_pretrained_encoder_must_match_the_policy_s_mode(tmp_path) -> None:
    from safetensors.torch import save_file

    from lerobot_normals.policies.visuo_normal.encoders import build_resnet18

    state = {k: v.contiguous() for k, v in build_resnet18(3).state_dict().items()}
    exported = tmp_path / "paper.safetensors"
    save_file(state, str(exported), metadata={"method": "byol", "input_normalization": "paper"})
    older = tmp_path / "older.safetensors"  # an export from before the option: it saw raw inputs
    save_file(state, str(older), metadata={"method": "byol"})
    foreign = tmp_path / "foreign.safetensors"  # not an export of lerobot-normals pretrain: not checked
    save_file(state, str(foreign))

    def encoder(path, mode):
        return VisuoNormalEncoder(
            _config("normal", encoder_init="path", normal_encoder_path=str(path), input_normalization=mode)
        )

    encoder(exported, "paper")
    encoder(older, "none")
    encoder(foreign, "paper")
    with pytest.raises(
        ValueError,
        match=r"with input_normalization='paper' but the policy has input_normalization='none': set --policy.input_normalization=paper",
    ):
        encoder(exported, "none")
    with pytest.raises(
        ValueError, match=r"with input_normalization='none' but the policy has input_normalization='paper'"
    ):
        encoder(older, "paper")
