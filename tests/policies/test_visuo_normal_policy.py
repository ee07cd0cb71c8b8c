"""visuo_normal policy: fusion modes, training, save/load, processors, cache, augmentation, errors."""

from __future__ import annotations

import urllib.error

import pytest
import torch
from lerobot.configs import NormalizationMode
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import (
    batch_to_transition,
    policy_action_to_transition,
    transition_to_batch,
    transition_to_policy_action,
)

import lerobot_policy_normals  # noqa: F401  (registers visuo_normal like the CLIs do)
from lerobot_normals.constants import KEY_GREEN_RGB
from lerobot_normals.normals import decode_normals
from lerobot_normals.normals.spatial import hflip_normals, hflip_visual
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.encoders import random_shift
from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy
from lerobot_normals.policies.visuo_normal.processor_visuo_normal import NormalDecodeProcessorStep
from tests.policies.synthetic_data import make_dataset
from tests.policies.visuo_normal_helpers import build, first_frames, train, with_deltas

FUSIONS = ["rgb", "normal", "early", "late"]


@pytest.mark.parametrize("fusion", FUSIONS)
def test_each_fusion_trains_and_loss_falls(tiny_dataset, fusion):
    policy, pre, _ = build(tiny_dataset, fusion=fusion)
    losses = train(policy, pre, tiny_dataset, steps=20, lr=2e-3)
    assert all(torch.isfinite(torch.tensor(losses)))
    first, last = sum(losses[:3]) / 3, sum(losses[-3:]) / 3
    assert last < 0.5 * first, (fusion, losses)


# The loss is the MSE of MEAN_STD-normalised actions, i.e. the fraction of the action variance left
# unexplained: predicting the mean scores 1.0 (measured at step 0: 0.89-0.98). After these 120 steps,
# over 6 seeds (init and batch order): min of the last 5 training losses 1.8e-5..4.1e-5, eval loss on
# the frames below 1.9e-5..5.2e-5. The bound, 1e-3 (R^2 >= 0.999), leaves ~20x over the worst seed.
OVERFIT_LOSS = 1e-3


def test_policy_overfits_tiny_dataset(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="late", chunk_size=4, n_action_steps=4)
    losses = train(policy, pre, tiny_dataset, steps=120, batch_size=20, lr=2e-3)
    assert min(losses[-5:]) < OVERFIT_LOSS, losses[-10:]
    # Evaluated without the cache (eval mode), the fit holds on the training frames.
    policy.eval()
    ds = with_deltas(tiny_dataset, policy.config)
    batch = pre(torch.utils.data.default_collate([ds[i] for i in range(0, 40, 3)]))
    with torch.no_grad():
        loss, _ = policy.forward(batch)
    assert loss.item() < OVERFIT_LOSS


def test_encoder_shapes(tiny_dataset):
    early, _, _ = build(tiny_dataset, fusion="early")
    assert early.encoder.fused_encoder.conv1.weight.shape == (64, 6, 7, 7)
    assert early.encoder.rgb_encoder is None and early.encoder.normal_encoder is None

    late, _, _ = build(tiny_dataset, fusion="late", late_fusion_hidden_dim=384)
    mlp = [m for m in late.encoder.fusion_mlp if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in mlp] == [(1024, 384), (384, 512)]
    assert late.encoder.rgb_encoder is not late.encoder.normal_encoder
    assert late.encoder.rgb_encoder.conv1.weight.shape == (64, 3, 7, 7)

    rgb, _, _ = build(tiny_dataset, fusion="rgb")
    assert rgb.encoder.normal_encoder is None and isinstance(rgb.encoder.fusion_mlp, torch.nn.Identity)


def test_frozen_encoders_stay_in_eval_and_are_not_optimised(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="late")
    policy.train()
    for trunk in policy.encoder.trunks():
        assert not trunk.training
        assert not any(p.requires_grad for p in trunk.parameters())
    bn = policy.encoder.rgb_encoder.bn1
    before = bn.running_mean.clone()
    train(policy, pre, tiny_dataset, steps=2)
    assert torch.equal(before, bn.running_mean)

    groups = policy.get_optim_params()
    assert isinstance(groups, list) and all(isinstance(g, dict) for g in groups)
    trunk_ids = {id(p) for t in policy.encoder.trunks() for p in t.parameters()}
    assert not trunk_ids & {id(p) for g in groups for p in g["params"]}

    unfrozen, _, _ = build(tiny_dataset, fusion="rgb", freeze_encoder=False, optimizer_lr_encoder=3e-5)
    groups = unfrozen.get_optim_params()
    assert len(groups) == 2 and groups[1]["lr"] == 3e-5
    assert {id(p) for p in unfrozen.encoder.rgb_encoder.parameters()} == {id(p) for p in groups[1]["params"]}


def test_a_trained_encoder_checkpoints_its_optimizer_state_with_lerobot(tiny_dataset, tmp_path):
    """lerobot-train saves the optimizer state with safetensors, which refuses channels-last moments."""
    from lerobot.optim.optimizers import load_optimizer_state, save_optimizer_state

    policy, pre, _ = build(tiny_dataset, fusion="early", freeze_encoder=False)
    assert not policy.encoder.channels_last
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    batch = pre(
        next(iter(torch.utils.data.DataLoader(with_deltas(tiny_dataset, policy.config), batch_size=4)))
    )
    policy.train()
    loss, _ = policy.forward(batch)
    loss.backward()
    optimizer.step()
    save_optimizer_state(optimizer, tmp_path)
    moments = optimizer.state_dict()["state"]
    fresh = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    restored = load_optimizer_state(fresh, tmp_path).state_dict()["state"]
    assert restored.keys() == moments.keys()
    assert all(torch.equal(restored[k]["exp_avg"], moments[k]["exp_avg"]) for k in moments)
    frozen, _, _ = build(tiny_dataset, fusion="early")
    assert frozen.encoder.channels_last
    assert frozen.encoder.fused_encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)


def test_save_load_round_trip_gives_identical_actions(tiny_dataset, tmp_path):
    policy, pre, post = build(tiny_dataset, fusion="early")
    train(policy, pre, tiny_dataset, steps=3)
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)

    loaded = VisuoNormalPolicy.from_pretrained(tmp_path)
    pre2 = PolicyProcessorPipeline.from_pretrained(
        tmp_path, "policy_preprocessor.json", to_transition=batch_to_transition, to_output=transition_to_batch
    )
    post2 = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        "policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    assert [s.__class__.__name__ for s in pre2.steps] == [s.__class__.__name__ for s in pre.steps]
    assert any(isinstance(s, NormalDecodeProcessorStep) for s in pre2.steps)

    obs = first_frames(tiny_dataset, 3)
    policy.eval()
    policy.reset()
    loaded.reset()
    a1 = post(policy.select_action(pre(dict(obs))))
    a2 = post2(loaded.select_action(pre2(dict(obs))))
    assert a1.shape == (3, 2)
    torch.testing.assert_close(a1, a2, rtol=0, atol=0)
    torch.testing.assert_close(
        policy.predict_action_chunk(pre(dict(obs))), loaded.predict_action_chunk(pre2(dict(obs)))
    )


def test_action_queue_and_temporal_ensembling(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="rgb", chunk_size=5, n_action_steps=3)
    policy.eval()
    batch = pre(first_frames(tiny_dataset, 1))
    chunk = policy.predict_action_chunk(batch)
    steps = [policy.select_action(batch) for _ in range(4)]
    torch.testing.assert_close(torch.stack(steps[:3], 1), chunk[:, :3])
    torch.testing.assert_close(steps[3], chunk[:, 0])  # queue refilled from a new chunk (same obs)

    ens, pre_e, _ = build(
        tiny_dataset, fusion="rgb", chunk_size=5, n_action_steps=1, temporal_ensemble_coeff=0.01
    )
    ens.eval()
    batch = pre_e(first_frames(tiny_dataset, 1))
    a = ens.select_action(batch)
    torch.testing.assert_close(a, ens.predict_action_chunk(batch)[:, 0])


def test_observation_history(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="late", n_obs_steps=2)
    assert policy.config.observation_delta_indices == [-1, 0]
    losses = train(policy, pre, tiny_dataset, steps=3)
    assert all(torch.isfinite(torch.tensor(losses)))
    policy.reset()
    action = policy.select_action(pre(first_frames(tiny_dataset, 1)))
    assert action.shape == (1, 2) and len(policy._obs_history[policy.rgb_key]) == 2


# ---- normals: decoding, normalisation, augmentation -------------------------------------------------


def test_normal_decode_step_and_normals_are_not_normalised(tiny_dataset):
    # RGB normalised with (ImageNet-like) stats patched into every camera key, as lerobot-train does.
    stats = {k: dict(v) for k, v in tiny_dataset.meta.stats.items()}
    for key in ("observation.images.wrist", "observation.normal"):
        stats[key]["mean"] = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
        stats[key]["std"] = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    cfg = VisuoNormalConfig(
        fusion="late",
        device="cpu",
        push_to_hub=False,
        normalization_mapping={
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        },
    )
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    make_policy(cfg, ds_meta=tiny_dataset.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=stats)
    raw = first_frames(tiny_dataset, 2)
    out = pre(dict(raw))
    expected, valid = decode_normals(raw["observation.normal"])
    torch.testing.assert_close(out["observation.normal"], expected)
    assert out["observation.normal"].abs().max() <= 1.0 and not valid.all()
    assert (out["observation.normal"][~valid.expand_as(expected)] == 0).all()
    rgb_expected = (raw["observation.images.wrist"] - stats["observation.images.wrist"]["mean"]) / stats[
        "observation.images.wrist"
    ]["std"]
    torch.testing.assert_close(out["observation.images.wrist"], rgb_expected, atol=1e-5, rtol=1e-5)
    names = [s.__class__.__name__ for s in pre.steps]
    assert names.index("NormalDecodeProcessorStep") < names.index("NormalizerProcessorStep")


def test_policies_that_read_no_normals_decode_none(tiny_dataset):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    raw = first_frames(tiny_dataset, 2)
    for fusion, decoded in (("rgb", False), ("none", False), ("normal", True)):
        cfg = VisuoNormalConfig(fusion=fusion, device="cpu", push_to_hub=False)
        make_policy(cfg, ds_meta=tiny_dataset.meta)
        pre, _ = make_pre_post_processors(cfg, dataset_stats=tiny_dataset.meta.stats)
        out = pre(dict(raw))["observation.normal"]
        # the stored image is in [0, 1]; decoded normals reach -1 (the tiny scene faces the camera: n_z < 0)
        assert (float(out.min()) < 0) is decoded, fusion


def test_normal_decode_rejects_already_decoded_input():
    step = NormalDecodeProcessorStep()
    n = torch.zeros(1, 3, 4, 4)
    n[:, 2] = -1.0
    with pytest.raises(ValueError, match="observation.normal"):
        step.observation({"observation.normal": n})
    # uint8 robot frames (H, W, 3) are accepted too.
    q = torch.zeros(4, 4, 3, dtype=torch.uint8)
    q[..., 2] = 0
    q[..., 0] = q[..., 1] = 128
    out = step.observation({"observation.normal": q})["observation.normal"]
    assert out.shape == (3, 4, 4)
    torch.testing.assert_close(out[:, 0, 0], torch.tensor([0.0, 0.0, -1.0]), atol=1e-2, rtol=0)


def test_horizontal_flip_negates_nx():
    n = torch.zeros(2, 3, 4, 5)
    n[:, 0, :, :2] = 0.6  # left part tilted towards +x
    n[:, 2] = -0.8
    flipped = hflip_normals(n)
    torch.testing.assert_close(flipped[:, 0], -n[:, 0].flip(-1))
    torch.testing.assert_close(flipped[:, 1:], n[:, 1:].flip(-1))
    assert flipped[0, 0, 0, -1] == -0.6 and flipped[0, 0, 0, 0] == 0.0
    torch.testing.assert_close(hflip_normals(flipped), n)
    rgb = torch.rand(2, 3, 4, 5)
    rgb_f, n_f = hflip_visual(rgb, n)
    torch.testing.assert_close(rgb_f, rgb.flip(-1))  # RGB is not negated
    torch.testing.assert_close(n_f, flipped)
    with pytest.raises(ValueError, match="3, H, W"):
        hflip_normals(torch.zeros(2, 4, 4))


def test_random_shift_applies_the_same_transform_to_rgb_and_normals():
    torch.manual_seed(0)
    base = torch.rand(6, 3, 16, 16)
    normals = base * 2 - 1
    rgb_s, n_s = random_shift([base, normals], pad=3)
    torch.testing.assert_close(n_s, rgb_s * 2 - 1)
    assert not torch.equal(rgb_s, base)


def test_random_shift_disables_feature_cache(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="late", random_shift_pad=4)
    train(policy, pre, tiny_dataset, steps=2)
    assert len(policy.feature_cache) == 0 and not policy._cache_active()


# ---- frozen-feature cache ---------------------------------------------------------------------------


def test_feature_cache_matches_fresh_encoding_and_invalidates(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="late")
    ds = with_deltas(tiny_dataset, policy.config)
    batch = pre(torch.utils.data.default_collate([ds[i] for i in range(6)]))
    policy.train()
    first, _ = policy.forward(batch)  # fills the cache
    assert len(policy.feature_cache) == 6
    second, _ = policy.forward(batch)  # served from the cache
    assert policy.feature_cache.hits == 6
    uncached = batch.copy()
    uncached.pop("index")
    fresh, _ = policy.forward(uncached)  # no index: always re-encodes
    torch.testing.assert_close(first, second)
    torch.testing.assert_close(second, fresh)

    # Encoder weights change -> the cache is cleared and features recomputed.
    with torch.no_grad():
        policy.encoder.normal_encoder.conv1.weight.mul_(1.5)
    changed_fresh, _ = policy.forward(uncached)
    changed_cached, _ = policy.forward(batch)
    torch.testing.assert_close(changed_cached, changed_fresh)
    assert not torch.allclose(changed_fresh, fresh)

    # Same index, different pixels (the data changed) -> that entry is recomputed, not served stale.
    altered = dict(batch)
    altered["observation.images.wrist"] = batch["observation.images.wrist"].flip(-1)
    altered_uncached = dict(altered)
    altered_uncached.pop("index")
    torch.testing.assert_close(policy.forward(altered)[0], policy.forward(altered_uncached)[0])


def test_feature_cache_verification_catches_stale_entries(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="rgb", feature_cache_verify_every=1)
    ds = with_deltas(tiny_dataset, policy.config)
    batch = pre(torch.utils.data.default_collate([ds[i] for i in range(4)]))
    policy.train()
    policy.forward(batch)
    # Corrupt a cached feature behind the cache's back: the periodic check must notice and clear.
    idx = int(batch["index"][0])
    feat, sig = policy.feature_cache.store[idx]
    policy.feature_cache.store[idx] = (feat + 1.0, sig)
    policy.forward(batch)
    assert len(policy.feature_cache) == 0


def test_feature_cache_turns_itself_off_under_dataset_augmentation(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="rgb")
    ds = with_deltas(tiny_dataset, policy.config)
    batch = pre(torch.utils.data.default_collate([ds[i] for i in range(8)]))
    policy.train()
    for _ in range(4):
        jittered = dict(batch)
        jittered["observation.images.wrist"] = (
            batch["observation.images.wrist"] + 0.05 * torch.rand(1)
        ).clamp(0, 1)
        policy.forward(jittered)
    assert not policy.feature_cache.enabled and len(policy.feature_cache) == 0


# ---- encoder initialisation -------------------------------------------------------------------------


def test_encoder_init_from_checkpoint_paths(tiny_dataset, tmp_path):
    import torchvision

    src = torchvision.models.resnet18(weights=None)
    torch.save({"state_dict": {f"encoder.{k}": v for k, v in src.state_dict().items()}}, tmp_path / "rgb.pt")
    from safetensors.torch import save_file

    other = torchvision.models.resnet18(weights=None)
    save_file(
        {k: v.contiguous() for k, v in other.state_dict().items()}, str(tmp_path / "normal.safetensors")
    )

    late, _, _ = build(
        tiny_dataset,
        fusion="late",
        encoder_init="path",
        rgb_encoder_path=str(tmp_path / "rgb.pt"),
        normal_encoder_path=str(tmp_path / "normal.safetensors"),
    )
    torch.testing.assert_close(late.encoder.rgb_encoder.layer3[0].conv1.weight, src.layer3[0].conv1.weight)
    torch.testing.assert_close(late.encoder.normal_encoder.conv1.weight, other.conv1.weight)

    early, _, _ = build(
        tiny_dataset, fusion="early", encoder_init="path", rgb_encoder_path=str(tmp_path / "rgb.pt")
    )
    torch.testing.assert_close(early.encoder.fused_encoder.conv1.weight[:, :3], src.conv1.weight)

    # A saved policy reloads from its own weights, without the (possibly gone) encoder checkpoints.
    late.save_pretrained(tmp_path / "saved")
    (tmp_path / "rgb.pt").rename(tmp_path / "moved.pt")
    reloaded = VisuoNormalPolicy.from_pretrained(tmp_path / "saved")
    torch.testing.assert_close(
        reloaded.encoder.rgb_encoder.layer3[0].conv1.weight, src.layer3[0].conv1.weight
    )

    torch.save({"not_resnet.weight": torch.zeros(2)}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a ResNet-18"):
        build(tiny_dataset, fusion="rgb", encoder_init="path", rgb_encoder_path=str(tmp_path / "bad.pt"))
    with pytest.raises(ValueError, match="normal_encoder_path"):
        VisuoNormalConfig(fusion="late", encoder_init="path", rgb_encoder_path="x.pt")


def test_imagenet_init_offline_gives_actionable_error(tiny_dataset, monkeypatch):
    def offline(*args, **kwargs):
        raise urllib.error.URLError("no network")

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", offline)
    with pytest.raises(RuntimeError, match=r"resnet18-f37072fd\.pth.*checkpoints"):
        build(tiny_dataset, fusion="rgb", encoder_init="imagenet")


# ---- keys and errors --------------------------------------------------------------------------------


def test_missing_keys_give_clear_errors(tmp_path, tiny_dataset):
    no_normals = make_dataset(tmp_path / "rgb_only", with_normals=False, n_episodes=1, n_frames=4)
    with pytest.raises(ValueError, match=r"observation\.normal.*observation\.images\.wrist"):
        build(no_normals, fusion="late")
    build(no_normals, fusion="rgb")  # RGB-only fusion needs no normals

    with pytest.raises(ValueError, match=r"depth camera 'observation\.images\.wrist_depth'"):
        build(no_normals, fusion="normal", normal_estimator="depth")

    two = make_dataset(tmp_path / "two", camera="front", n_episodes=1, n_frames=4)
    policy, _, _ = build(two, fusion="rgb")  # single camera auto-picked although it is not 'wrist'
    assert policy.rgb_key == "observation.images.front"

    policy, pre, _ = build(tiny_dataset, fusion="late")
    batch = pre(first_frames(tiny_dataset, 1))
    batch.pop("observation.normal")
    with pytest.raises(ValueError, match=r"lacks 'observation\.normal'"):
        policy.select_action(batch)
    bad = pre(first_frames(tiny_dataset, 1))
    bad["observation.images.wrist"] = bad["observation.images.wrist"][:, :2]
    with pytest.raises(ValueError, match=r"observation\.images\.wrist: expected"):
        policy.predict_action_chunk(bad)
    nan = pre(first_frames(tiny_dataset, 1))
    nan["observation.images.wrist"][0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        policy.predict_action_chunk(nan)
    with pytest.raises(ValueError, match="fusion"):
        VisuoNormalConfig(fusion="middle")


def test_depth_camera_is_not_an_rgb_camera(tmp_path):
    ds = make_dataset(
        tmp_path / "depth", camera="front", with_normals=False, with_depth=True, n_episodes=1, n_frames=4
    )
    cfg = VisuoNormalConfig(fusion="rgb", device="cpu", push_to_hub=False)
    from lerobot.policies.factory import make_policy

    policy = make_policy(cfg, ds_meta=ds.meta)
    assert policy.rgb_key == "observation.images.front"
    assert cfg.depth_key == "observation.images.front_depth"


def test_live_normal_estimation_from_depth(tmp_path):
    pytest.importorskip("lerobot_normals.processor")
    ds = make_dataset(tmp_path / "depth_only", with_normals=False, with_depth=True, n_episodes=1, n_frames=6)
    policy, pre, _ = build(ds, fusion="late", normal_estimator="depth", normal_estimator_depth_unit="mm")
    names = [s.__class__.__name__ for s in pre.steps]
    assert names.index("NormalDecodeProcessorStep") < names.index("NormalEstimationProcessorStep")
    assert names.index("NormalEstimationProcessorStep") < names.index("NormalizerProcessorStep")
    out = pre(first_frames(ds, 2))
    n = out["observation.normal"]
    assert n.shape == (2, 3, 64, 64)
    norm = torch.linalg.vector_norm(n, dim=1)
    valid = norm > 0
    assert valid.float().mean() > 0.8
    torch.testing.assert_close(norm[valid], torch.ones_like(norm[valid]), atol=1e-4, rtol=0)
    assert (n[:, 2][valid] < 0).all()  # facing the camera
    losses = train(policy, pre, ds, steps=2, batch_size=3)
    assert all(torch.isfinite(torch.tensor(losses)))


def test_dataset_normals_win_over_live_estimation(tmp_path):
    pytest.importorskip("lerobot_normals.processor")
    ds = make_dataset(tmp_path / "both", with_normals=True, with_depth=True, n_episodes=1, n_frames=3)
    _, pre, _ = build(ds, fusion="normal", normal_estimator="depth")
    raw = first_frames(ds, 2)
    out = pre(dict(raw))
    torch.testing.assert_close(out["observation.normal"], decode_normals(raw["observation.normal"])[0])


def test_per_camera_normal_key(tmp_path):
    ds = make_dataset(tmp_path / "cam", normal_key="observation.normal.wrist", n_episodes=1, n_frames=6)
    policy, pre, _ = build(ds, fusion="early")
    assert policy.normal_key == "observation.normal.wrist"
    out = pre(first_frames(ds, 2))
    assert out["observation.normal.wrist"].min() < 0  # decoded to [-1, 1]
    losses = train(policy, pre, ds, steps=2, batch_size=3)
    assert all(torch.isfinite(torch.tensor(losses)))


def test_greenscreen_augmentation_replaces_rgb_background_only(tiny_dataset):
    _, pre_aug, _ = build(tiny_dataset, fusion="late", greenscreen_p=1.0)
    _, pre_plain, _ = build(tiny_dataset, fusion="late")
    names = [s.__class__.__name__ for s in pre_aug.steps]
    assert (
        names.index("NormalDecodeProcessorStep")
        < names.index("GreenScreenAugmentStep")
        < names.index("NormalizerProcessorStep")
    )
    raw = first_frames(tiny_dataset, 2)
    raw["action"] = torch.stack([tiny_dataset[i]["action"] for i in range(2)])
    rgb = raw["observation.images.wrist"].clone()
    rgb[..., :, : rgb.shape[-1] // 2] = (
        torch.tensor(KEY_GREEN_RGB).view(3, 1, 1) / 255.0
    )  # key-green left half
    raw["observation.images.wrist"] = rgb
    with torch.enable_grad():  # a training batch: gradients on and an action present
        aug = pre_aug(dict(raw))
        plain = pre_plain(dict(raw))
    half = rgb.shape[-1] // 2
    assert not torch.allclose(
        aug["observation.images.wrist"][..., : half - 3], plain["observation.images.wrist"][..., : half - 3]
    )
    torch.testing.assert_close(
        aug["observation.images.wrist"][..., half + 3 :], plain["observation.images.wrist"][..., half + 3 :]
    )
    assert torch.equal(aug["observation.normal"], plain["observation.normal"])
    with torch.no_grad():  # evaluation: never augmented
        evaluated = pre_aug({k: v for k, v in raw.items() if k != "action"})
    torch.testing.assert_close(evaluated["observation.images.wrist"], plain["observation.images.wrist"])
    with pytest.raises(ValueError, match="greenscreen_p"):
        VisuoNormalConfig(greenscreen_p=1.5)
