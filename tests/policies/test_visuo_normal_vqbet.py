"""``--policy.head=vqbet``: LeRobot's VQ-BeT head over the visuo_normal encoders.

Config (DynaMo's defaults, errors), the adapter (LeRobot's own classes), the two training phases and
their optimizer groups, (B, 10, F) windows, the rollout's feature queue, the frozen-feature cache over
windows, save/load, a tiny overfit and a ``lerobot-train`` smoke run.
"""

from __future__ import annotations

import json

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.vqbet.modeling_vqbet import VQBeTHead, VqVae
from lerobot.policies.vqbet.vqbet_utils import GPT, ResidualVQ

import lerobot_policy_normals  # noqa: F401  (registers visuo_normal like the CLIs do)
from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import HEADS, VisuoNormalConfig
from lerobot_normals.policies.visuo_normal.heads import HEADS as HEAD_REGISTRY
from lerobot_normals.policies.visuo_normal.heads import LeRobotVQBeTSettings, VQBeTHeadAdapter
from lerobot_normals.policies.visuo_normal.modeling_visuo_normal import VisuoNormalPolicy
from tests.policies.synthetic_data import make_dataset
from tests.policies.test_visuo_normal_cli import _run
from tests.policies.visuo_normal_helpers import build, with_deltas

# A small VQ-BeT (the defaults, 6x120 GPT and 512-d VQ-VAE, are DynaMo's): keeps a step in milliseconds.
SMALL_VQ = {
    "vqbet_gpt_n_layer": 1,
    "vqbet_gpt_n_head": 2,
    "vqbet_gpt_hidden_dim": 32,
    "vqbet_gpt_output_dim": 32,
    "vqbet_vqvae_embedding_dim": 32,
    "vqbet_vqvae_enc_hidden_dim": 32,
    "vqbet_n_vqvae_training_steps": 3,
}
SIZE, STATE, ACT, B, T = 32, 3, 2, 4, 10


def _policy(fusion: str = "rgb", seed: int = 0, **overrides) -> VisuoNormalPolicy:
    cfg = VisuoNormalConfig(
        device="cpu", push_to_hub=False, head="vqbet", fusion=fusion, **{**SMALL_VQ, **overrides}
    )
    cfg.input_features = {
        "observation.images.wrist": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.normal": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (ACT,))}
    torch.manual_seed(seed)
    return VisuoNormalPolicy(cfg)


def _window_batch(seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    normals = torch.nn.functional.normalize(torch.randn(B, T, 3, SIZE, SIZE, generator=g), dim=2)
    return {
        "observation.images.wrist": torch.rand(B, T, 3, SIZE, SIZE, generator=g),
        "observation.normal": normals,
        "observation.state": torch.randn(B, T, STATE, generator=g),
        "action": torch.randn(B, T, ACT, generator=g),
    }


def _discretise(policy: VisuoNormalPolicy, batch: dict) -> None:
    policy.train()
    for _ in range(policy.config.vqbet_n_vqvae_training_steps):
        loss, _ = policy.forward(batch)
        loss.backward()
    assert policy.head.discretized


# ---- config ------------------------------------------------------------------------------------------


def test_vqbet_defaults_are_dynamos_and_transformer_defaults_unchanged():
    cfg = VisuoNormalConfig(head="vqbet")
    assert (cfg.n_obs_steps, cfg.chunk_size, cfg.n_action_steps) == (10, 1, 1)
    assert (cfg.optimizer_lr, cfg.optimizer_weight_decay, cfg.dropout) == (5.5e-5, 2e-4, 0.0)
    assert (cfg.vqbet_gpt_n_layer, cfg.vqbet_gpt_n_head, cfg.vqbet_gpt_hidden_dim) == (6, 6, 120)
    assert (cfg.vqbet_vqvae_n_embed, cfg.vqbet_vqvae_groups, cfg.vqbet_vqvae_embedding_dim) == (16, 2, 512)
    assert cfg.vqbet_vqvae_enc_hidden_dim == 128 and cfg.vqbet_offset_loss_weight == 100.0
    assert (cfg.vqbet_primary_code_loss_weight, cfg.vqbet_secondary_code_loss_weight) == (5.0, 0.5)
    assert cfg.vqbet_softmax_temperature == 1.0
    assert (cfg.optimizer_vqvae_lr, cfg.optimizer_vqvae_weight_decay) == (1e-3, 1e-4)
    assert cfg.observation_delta_indices == list(range(-9, 1))
    assert cfg.action_delta_indices == list(range(-9, 1))  # every window step predicts its own action
    # explicit values win over the head's defaults
    assert VisuoNormalConfig(head="vqbet", n_obs_steps=4, optimizer_lr=1e-3).n_obs_steps == 4
    base = VisuoNormalConfig()
    assert (base.head, base.n_obs_steps, base.chunk_size, base.n_action_steps) == ("transformer", 1, 10, 10)
    assert (base.optimizer_lr, base.optimizer_weight_decay, base.dropout) == (1e-4, 1e-4, 0.1)
    assert base.action_delta_indices == list(range(10))
    assert set(HEADS) == set(HEAD_REGISTRY)  # the config's list of names is the registry's


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"head": "diffusion"}, r"head: expected one of \('transformer', 'vqbet'\), got 'diffusion'"),
        ({"head": "vqbet", "vqbet_vqvae_groups": 3}, "vqbet_vqvae_groups"),
        ({"head": "vqbet", "vqbet_gpt_hidden_dim": 100}, "vqbet_gpt_hidden_dim=100 must be divisible"),
        ({"head": "vqbet", "vqbet_n_vqvae_training_steps": 0}, "vqbet_n_vqvae_training_steps"),
        ({"head": "vqbet", "vqbet_softmax_temperature": 0.0}, "vqbet_softmax_temperature"),
    ],
)
def test_config_errors_name_the_field(overrides, match):
    with pytest.raises(ValueError, match=match):
        VisuoNormalConfig(**overrides)


# ---- adapter -----------------------------------------------------------------------------------------


def test_adapter_reuses_lerobots_vqbet_classes():
    policy = _policy()
    head = policy.head
    assert isinstance(head, VQBeTHeadAdapter)
    assert isinstance(head.gpt, GPT) and isinstance(head.action_head, VQBeTHead)
    assert isinstance(head.vqvae, VqVae) and isinstance(head.vqvae.vq_layer, ResidualVQ)
    s = head.settings
    assert isinstance(s, LeRobotVQBeTSettings)
    assert (s.gpt_input_dim, s.gpt_block_size, s.action_chunk_size) == (512, 10, 1)  # features fed directly
    assert head.gpt.transformer.wte.in_features == 512
    assert head.vqvae.vq_layer.layers[0].codebook_size == policy.config.vqbet_vqvae_n_embed


def test_checkpoint_from_before_the_head_registry_loads(tmp_path):
    """The transformer head's weights used to sit on the policy (``transformer.*``, not ``head.transformer.*``):
    such a checkpoint still loads, through the policy's load_state_dict pre-hook, and acts the same."""
    from safetensors.torch import load_file, save_file

    cfg = VisuoNormalConfig(
        device="cpu",
        push_to_hub=False,
        fusion="late",
        dim_model=32,
        n_heads=2,
        n_layers=1,
        dim_feedforward=64,
    )
    cfg.input_features = _policy().config.input_features
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (ACT,))}
    torch.manual_seed(0)
    policy = VisuoNormalPolicy(cfg)
    policy.save_pretrained(tmp_path / "model")
    weights = load_file(tmp_path / "model" / "model.safetensors")
    legacy = {k.removeprefix("head."): v for k, v in weights.items()}
    assert "transformer.layers.0.linear1.weight" in legacy and "obs_proj.1.weight" in legacy
    save_file(legacy, tmp_path / "model" / "model.safetensors")
    loaded = VisuoNormalPolicy.from_pretrained(tmp_path / "model")
    batch = {k: v[:, -1] for k, v in _window_batch().items() if k != "action"}
    policy.eval()
    loaded.eval()
    torch.testing.assert_close(
        loaded.predict_action_chunk(batch), policy.predict_action_chunk(batch), rtol=0, atol=0
    )


# ---- training phases ---------------------------------------------------------------------------------


def test_phase_switch_losses_gradients_and_optimizer_groups():
    policy = _policy(fusion="late")
    batch = _window_batch()
    head = policy.head
    vq_ids = {id(p) for p in head.vqvae_parameters()}
    groups = policy.get_optim_params()
    assert [g.get("lr") for g in groups] == [None, 1e-3]  # head at the preset's lr, the VQ-VAE its own
    assert groups[1]["weight_decay"] == 1e-4 and {id(p) for p in groups[1]["params"]} == vq_ids
    assert not vq_ids & {id(p) for p in groups[0]["params"]}
    opt = policy.config.get_optimizer_preset().build(groups)
    assert opt.param_groups[0]["lr"] == 5.5e-5 and opt.param_groups[0]["weight_decay"] == 2e-4

    policy.train()
    for step in range(3):  # phase 1: the VQ-VAE loss; only the VQ-VAE gets gradients
        opt.zero_grad()
        loss, info = policy.forward(batch)
        assert info["vqvae_phase"] == 1.0 and "recon_l1_error" in info
        loss.backward()
        assert all(p.grad is None for p in head.gpt.parameters())
        assert any(p.grad is not None for p in head.vqvae.encoder.parameters())
        opt.step()
        assert head.discretized == (step == 2)
    assert int(head.vqvae_steps) == 3
    frozen = {n: p.detach().clone() for n, p in head.vqvae.named_parameters()}

    opt.zero_grad()
    loss, info = policy.forward(batch)  # phase 2: VQ-BeT's code + offset loss
    assert all(not p.requires_grad for p in head.vqvae_parameters())  # frozen after discretisation
    assert info["vqvae_phase"] == 0.0 and {"classification_loss", "offset_loss"} <= set(info)
    w = policy.config
    torch.testing.assert_close(
        loss.detach(),
        torch.tensor(info["classification_loss"] + w.vqbet_offset_loss_weight * info["offset_loss"]),
    )
    loss.backward()
    assert all(p.grad is not None for p in head.gpt.parameters())
    opt.step()
    assert all(torch.equal(p, frozen[n]) for n, p in head.vqvae.named_parameters())
    # the optimizer groups keep their layout after the switch (a resumed run's state loads into them)
    assert [len(g["params"]) for g in policy.get_optim_params()] == [len(g["params"]) for g in groups]


def test_window_shapes():
    policy = _policy(fusion="early")
    batch = _window_batch()
    features, state = policy._inputs(batch, use_cache=False)
    assert features.shape == (B, T, 512) and state.shape == (B, T, STATE)
    assert policy.head(features, state).shape == (B, 1, ACT)
    policy.eval()
    assert policy.predict_action_chunk(batch).shape == (B, 1, ACT)
    with pytest.raises(ValueError, match="expected 10 observation steps, got 3"):
        policy.predict_action_chunk({k: v[:, :3] for k, v in batch.items()})
    with pytest.raises(ValueError, match=r"n_obs_steps \+ chunk_size - 1 = 10"):
        policy.forward({**batch, "action": batch["action"][:, :1]})


# ---- rollout -----------------------------------------------------------------------------------------


def _count_encoded_frames(policy) -> list[int]:
    """Wrap the policy's frozen encoder; the returned list gets the batch size of every call."""
    calls: list[int] = []
    encode = policy.encoder.encode_frozen

    def counting(rgb, normals):
        calls.append(rgb.shape[0])
        return encode(rgb, normals)

    policy.encoder.encode_frozen = counting
    return calls


def test_feature_queue_encodes_one_frame_per_step_and_matches_the_window():
    policy = _policy(fusion="late")
    _discretise(policy, _window_batch())
    policy.eval()
    policy.reset()
    calls = _count_encoded_frames(policy)
    window = _window_batch(seed=5)
    frames = [{k: v[:1, i] for k, v in window.items() if k != "action"} for i in range(T)]
    for i in range(4):
        assert policy.select_action(frames[i]).shape == (1, ACT)
    assert calls == [1, 1, 1, 1]  # one frame encoded per call, the first one included
    hist = policy._feature_history["features"]
    assert len(hist) == T
    # the window the head sees: frame 0 seven times (the first step fills it), then frames 1..3
    expected = {
        k: torch.cat([v[:1, :1].expand(1, 7, *v.shape[2:]), v[:1, 1:4]], 1) for k, v in window.items()
    }
    expected.pop("action")
    torch.manual_seed(7)
    queued = policy.head(torch.stack(list(hist), 1), torch.stack(list(policy._feature_history["state"]), 1))
    torch.manual_seed(7)
    fresh = policy.predict_action_chunk(expected)
    torch.testing.assert_close(queued, fresh, rtol=1e-4, atol=1e-5)
    policy.reset()
    assert policy._feature_history == {}


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    policy = _policy(fusion="late")
    _discretise(policy, _window_batch())
    policy.save_pretrained(tmp_path / "model")
    loaded = VisuoNormalPolicy.from_pretrained(tmp_path / "model")
    assert loaded.config.head == "vqbet" and loaded.config.n_obs_steps == 10
    assert loaded.head.discretized and all(not p.requires_grad for p in loaded.head.vqvae_parameters())
    window = _window_batch(seed=9)
    frames = [{k: v[:, i] for k, v in window.items() if k != "action"} for i in range(T)]
    actions = []
    for p in (policy, loaded):
        p.eval()
        p.reset()
        torch.manual_seed(11)  # the codes are sampled (softmax temperature 1.0)
        actions.append(torch.stack([p.select_action(f) for f in frames]))
    torch.testing.assert_close(actions[0], actions[1], rtol=0, atol=0)


# ---- frozen-feature cache over windows ---------------------------------------------------------------


def test_frozen_cache_encodes_each_frame_once_over_windows(tiny_dataset):
    policy, pre, _ = build(tiny_dataset, fusion="rgb", head="vqbet", **SMALL_VQ)
    ds = with_deltas(tiny_dataset, policy.config)
    _discretise(policy, pre(torch.utils.data.default_collate([ds[i] for i in range(8)])))
    policy.feature_cache.clear()
    policy.feature_cache.hits = policy.feature_cache.misses = 0
    calls = _count_encoded_frames(policy)
    # samples 0..7: windows of 10 starting before the episode (padded with frame 0), 80 frame slots
    batch = pre(torch.utils.data.default_collate([ds[i] for i in range(8)]))
    cached = policy._inputs(batch, use_cache=True)[0]
    assert sum(calls) == 8 and len(policy.feature_cache) == 8  # frames 0..7, each encoded once
    more = pre(torch.utils.data.default_collate([ds[i] for i in range(6, 12)]))
    policy._inputs(more, use_cache=True)
    assert sum(calls) == 8 + 4  # only frames 8..11 are new
    calls.clear()
    fresh = policy._inputs(batch, use_cache=False)[0]
    assert sum(calls) == 80
    torch.testing.assert_close(cached, fresh)
    loss, info = policy.forward(batch)
    assert info["feature_cache_hit_rate"] > 0.5


# ---- learning ----------------------------------------------------------------------------------------


def overfit_losses(seed: int, steps: int = 150) -> list[float]:
    """Phase-2 losses of a blind vqbet policy trained on one fixed batch of 16 windows (20 VQ-VAE steps
    first); the action is a function of the state, so the batch can be fitted."""
    policy = _policy(fusion="none", seed=seed, vqbet_n_vqvae_training_steps=20)
    g = torch.Generator().manual_seed(2)
    state = torch.randn(16, T, STATE, generator=g)
    batch = {"observation.state": state, "action": torch.tanh(1.5 * state[..., :ACT])}
    opt = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    opt.param_groups[0]["lr"] = 1e-3  # the head's group; DynaMo's 5.5e-5 is for 1000 epochs, not 150 steps
    policy.train()
    losses = []
    while len(losses) < steps:
        opt.zero_grad()
        loss, info = policy.forward(batch)
        loss.backward()
        opt.step()
        if info["vqvae_phase"] == 0.0:
            losses.append(loss.item())
    return losses


# Phase 2's loss is 5 x focal(primary) + 0.5 x focal(secondary) + 100 x L1(offset), in normalised action
# units. It starts at 490-960: after 20 VQ-VAE steps the decoded codes are far off, and the offsets must
# make up for them. The codes are sampled, so single losses jump: 10-step means are compared. Measured
# over seeds 0-5 (overfit_losses(seed), one torch thread): the last 10 steps' mean is 0.020-0.029 of the
# first 10's (14-24 against 490-960). The bound, 0.1, leaves 3.4x over the worst seed; a head that does
# not learn (lr 0) stays near 1.
OVERFIT_RATIO = 0.1


def test_tiny_overfit_loss_decreases():
    losses = overfit_losses(seed=0)
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert last < OVERFIT_RATIO * first, (first, last, losses[-10:])


# ---- lerobot-train -----------------------------------------------------------------------------------


@pytest.mark.slow  # two lerobot-train runs of 10-frame windows (timed in the docstring)
def test_lerobot_train_vqbet_head_and_resume_mid_vqvae_phase(tmp_path):
    """lerobot-train with the vqbet head, stopped inside the VQ-VAE phase (2 of its 3 steps) and resumed
    with ``--resume``: the phase goes on from its saved count (``vqvae_steps``, which LeRobot's own
    VQBeTPolicy keeps only in memory), ends after one more step, and the policy phase follows.
    49.6 CPU-s with the fork server's start (2-core VM beside a training job, 2026-12-18): slow."""
    from safetensors.torch import load_file

    data = tmp_path / "data"
    make_dataset(data, n_episodes=2, n_frames=8)
    out = tmp_path / "run"
    small = [f"--policy.{k}={v}" for k, v in SMALL_VQ.items()]  # 3 VQ-VAE steps
    _run(
        [
            "--policy.type=visuo_normal",
            "--policy.head=vqbet",
            "--policy.fusion=rgb",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--dataset.repo_id=local/visuo_normal_test",
            f"--dataset.root={data}",
            "--dataset.video_backend=pyav",
            "--num_workers=0",
            "--batch_size=4",
            "--log_freq=1",
            "--save_freq=2",
            "--steps=2",
            f"--output_dir={out}",
            *small,
        ],
        cwd=tmp_path,
    )
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["head"] == "vqbet" and cfg["n_obs_steps"] == 10 and cfg["chunk_size"] == 1
    state = load_file(ckpt / "model.safetensors")
    assert int(state["head.vqvae_steps"]) == 2  # stopped inside the VQ-VAE phase
    assert not bool(state["head.action_head.vqvae_model.discretized"])
    _run([f"--config_path={ckpt / 'train_config.json'}", "--resume=true", "--steps=4"], cwd=tmp_path)
    final = out / "checkpoints" / "last" / "pretrained_model"
    step = json.loads((out / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())
    assert step["step"] == 4
    state = load_file(final / "model.safetensors")
    # one more VQ-VAE step (3 in all), then a policy step; a count restarted at 0 would be 2 here, its
    # codebook not yet frozen
    assert int(state["head.vqvae_steps"]) == 3 and bool(state["head.action_head.vqvae_model.discretized"])
    loaded = VisuoNormalPolicy.from_pretrained(final)
    assert loaded.head.discretized
