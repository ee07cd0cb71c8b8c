"""The visuo_normal action heads, one class per head behind one registry (``--policy.head=<name>``).

Contract of a head (what :class:`.modeling_visuo_normal.VisuoNormalPolicy` relies on):

- built as ``HEADS.build(name, config, feature_dim, state_dim, action_dim)``: ``feature_dim`` is the size
  of one frame's fused visual feature (512, or None for the blind ``fusion='none'`` policy), ``state_dim``
  the robot state's size (None when the state is not used);
- ``forward(features, state)``: ``features`` (B, T, feature_dim) or None, ``state`` (B, T, state_dim) or
  None, T = ``n_obs_steps`` -> the action chunk of the window's last step, (B, chunk_size, action_dim),
  in normalised action units;
- ``loss(features, state, batch, reduction)`` -> (loss, info of floats), ``batch['action']`` laid out as
  the config's ``action_delta_indices`` ask;
- ``needs_observations``: False while the head's loss needs no observation (the VQ-VAE phase of VQ-BeT),
  so the policy skips the encoders;
- ``uses_feature_queue``: at rollout the policy keeps the last ``n_obs_steps`` *encoded* frames and
  encodes one frame per step (the transformer head keeps its raw-frame history, as before);
- ``optim_groups(exclude)``: extra optimizer groups the head wants (the VQ-VAE's own lr / wd), each
  listing its parameters, which the policy then leaves out of its default group.

Why a registry: the heads differ in their loss, their training phases and their defaults, not in the
encoders; LeRobot's own VQ-BeT (``lerobot.policies.vqbet``) hard-wires its ResNet and one image, so it
cannot take RGB + normals. Its ``GPT``, ``VQBeTHead`` and ``VqVae`` only read config attributes, so the
``vqbet`` head reuses them unchanged through :class:`LeRobotVQBeTSettings`, the one place that maps our
config onto the attribute names they read.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs import PolicyFeature
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig
from lerobot_normals.registry import Registry

logger = logging.getLogger(__name__)

__all__ = ["HEADS", "LeRobotVQBeTSettings", "TransformerHead", "VQBeTHeadAdapter"]

HEADS: Registry[nn.Module] = Registry("visuo_normal head")


@HEADS.register("transformer")
class TransformerHead(nn.Module):
    """BAKU-style head: per observation step the tokens [visual, state?, action] go through a causal
    transformer; the last action token is decoded by an MLP into ``chunk_size`` actions (masked MSE)."""

    needs_observations = True
    uses_feature_queue = False

    def __init__(
        self, config: VisuoNormalConfig, feature_dim: int | None, state_dim: int | None, action_dim: int
    ):
        super().__init__()
        self.config = config
        d = config.dim_model
        # Built in the order the policy always built them, so a seed gives the same initial weights.
        self.obs_proj = (
            nn.Sequential(nn.LayerNorm(feature_dim), nn.Linear(feature_dim, d)) if feature_dim else None
        )
        self.state_proj = nn.Linear(state_dim, d) if state_dim else None
        self.tokens_per_step = 1 + int(feature_dim is not None) + int(state_dim is not None)
        self.action_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, config.n_obs_steps * self.tokens_per_step, d))
        nn.init.normal_(self.action_token, std=0.02)
        nn.init.normal_(self.pos_embed, std=0.02)
        layer = nn.TransformerEncoderLayer(
            d,
            config.n_heads,
            config.dim_feedforward,
            config.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.transformer = nn.TransformerEncoder(
            layer, config.n_layers, norm=nn.LayerNorm(d), enable_nested_tensor=False
        )
        n = config.n_obs_steps * self.tokens_per_step
        self.register_buffer(
            "causal_mask", torch.triu(torch.full((n, n), float("-inf")), diagonal=1), persistent=False
        )
        self.action_dim = action_dim
        h = config.action_head_hidden_dim
        self.action_head = nn.Sequential(
            nn.Linear(d, h),
            nn.GELU(),
            nn.Linear(h, h),
            nn.GELU(),
            nn.Linear(h, config.chunk_size * action_dim),
        )

    def optim_groups(self) -> list[dict[str, Any]]:
        return []

    def forward(self, features: Tensor | None, state: Tensor | None) -> Tensor:
        tokens = []
        if self.obs_proj is not None:
            tokens.append(self.obs_proj(features))
        if self.state_proj is not None:
            tokens.append(self.state_proj(state))
        b, t = tokens[0].shape[:2]
        tokens.append(self.action_token.expand(b, t, -1))
        x = torch.stack(tokens, dim=2).reshape(b, t * self.tokens_per_step, -1) + self.pos_embed
        x = self.transformer(x, mask=self.causal_mask, is_causal=True)
        out = self.action_head(x[:, -1])
        return out.reshape(b, self.config.chunk_size, self.action_dim)

    def check_target(self, batch: dict[str, Tensor]) -> Tensor:
        target = batch[ACTION]
        if target.ndim == 2:
            target = target.unsqueeze(1)
        if target.shape[1:] != (self.config.chunk_size, self.action_dim):
            raise ValueError(
                f"{ACTION}: expected shape (B, {self.config.chunk_size}, {self.action_dim}), got {tuple(target.shape)}"
            )
        return target

    def loss(
        self, features: Tensor | None, state: Tensor | None, batch: dict[str, Tensor], reduction: str = "mean"
    ) -> tuple[Tensor, dict[str, float]]:
        """Masked MSE between the predicted chunk and ``batch['action']`` (B, chunk_size, action_dim)."""
        target = self.check_target(batch)
        pred = self(features, state)
        err = (pred - target) ** 2
        pad = batch.get(f"{ACTION}_is_pad")
        valid = (
            torch.ones(err.shape[:2], dtype=err.dtype, device=err.device)
            if pad is None
            else (~pad).to(err.dtype)
        )
        per_sample = (err.mean(-1) * valid).sum(1) / valid.sum(1).clamp_min(1.0)
        loss = per_sample if reduction == "none" else per_sample.mean()
        return loss, {"mse": float(per_sample.mean().detach())}


@dataclass(frozen=True)
class LeRobotVQBeTSettings:
    """The attributes LeRobot 0.6's ``GPT``, ``VQBeTHead`` and ``VqVae`` read from their config, under
    ``VQBeTConfig``'s names, built once from a :class:`VisuoNormalConfig` (:meth:`from_config`).

    Declared as a dataclass, not a ``VQBeTConfig``: that one validates a single camera and its own
    ResNet, which this policy does not use. A LeRobot upgrade that reads a new attribute fails at build
    time with an AttributeError naming it, rather than silently taking a LeRobot default.
    """

    action_feature: PolicyFeature
    action_chunk_size: int
    gpt_block_size: int
    gpt_input_dim: int
    gpt_output_dim: int
    gpt_n_layer: int
    gpt_n_head: int
    gpt_hidden_dim: int
    dropout: float
    vqvae_n_embed: int
    vqvae_embedding_dim: int
    vqvae_enc_hidden_dim: int
    sequentially_select: bool
    bet_softmax_temperature: float
    offset_loss_weight: float
    primary_code_loss_weight: float
    secondary_code_loss_weight: float

    @classmethod
    def from_config(cls, config: VisuoNormalConfig, gpt_input_dim: int) -> LeRobotVQBeTSettings:
        return cls(
            action_feature=config.action_feature,
            action_chunk_size=config.chunk_size,
            gpt_block_size=config.n_obs_steps,  # one token per observation step
            gpt_input_dim=gpt_input_dim,
            gpt_output_dim=config.vqbet_gpt_output_dim,
            gpt_n_layer=config.vqbet_gpt_n_layer,
            gpt_n_head=config.vqbet_gpt_n_head,
            gpt_hidden_dim=config.vqbet_gpt_hidden_dim,
            dropout=config.dropout,
            vqvae_n_embed=config.vqbet_vqvae_n_embed,
            vqvae_embedding_dim=config.vqbet_vqvae_embedding_dim,
            vqvae_enc_hidden_dim=config.vqbet_vqvae_enc_hidden_dim,
            sequentially_select=config.vqbet_sequentially_select,
            bet_softmax_temperature=config.vqbet_softmax_temperature,
            offset_loss_weight=config.vqbet_offset_loss_weight,
            primary_code_loss_weight=config.vqbet_primary_code_loss_weight,
            secondary_code_loss_weight=config.vqbet_secondary_code_loss_weight,
        )


@HEADS.register("vqbet")
class VQBeTHeadAdapter(nn.Module):
    """LeRobot's VQ-BeT head over our encoders' features, as DynaMo's kitchen VQ-BeT runs it.

    Tokens: one per observation step, the fused 512-d visual feature fed to the GPT directly (DynaMo:
    ``gpt_input_dim`` = the encoder's feature size); with the robot state, a Linear(state_dim, 512)
    projection is added to that token (the blind policy's token is the projection alone). The GPT
    (``lerobot.policies.vqbet.vqbet_utils.GPT``, causal) gives one output per step, and LeRobot's
    ``VQBeTHead`` turns each into code logits + offsets: as in BeT, every step of the window predicts its
    own action chunk in training; the rollout uses the last step's.

    Two phases, as LeRobot's ``VQBeTPolicy.forward``: until the VQ-VAE is discretised the loss is
    ``VQBeTHead.discretize`` (the residual VQ-VAE fitted on the batch's action chunks); after
    ``vqbet_n_vqvae_training_steps`` calls its codebook is frozen (``discretized`` buffer, saved with the
    policy) and the loss is ``VQBeTHead.loss_fn`` (focal code losses + offset L1). The steps taken are
    kept in the ``vqvae_steps`` buffer, so a resumed run continues phase 1 where it stopped (LeRobot
    keeps them in a plain attribute and restarts the count).
    """

    uses_feature_queue = True

    def __init__(
        self, config: VisuoNormalConfig, feature_dim: int | None, state_dim: int | None, action_dim: int
    ):
        super().__init__()
        from lerobot.policies.vqbet.modeling_vqbet import VQBeTHead
        from lerobot.policies.vqbet.vqbet_utils import GPT

        from lerobot_normals.policies.visuo_normal.encoders import FEATURE_DIM

        self.config = config
        d = feature_dim or FEATURE_DIM
        self.settings = LeRobotVQBeTSettings.from_config(config, gpt_input_dim=d)
        self.feature_dim = feature_dim
        self.state_proj = nn.Linear(state_dim, d) if state_dim else None
        self.gpt = GPT(self.settings)
        self.action_head = VQBeTHead(self.settings)
        self.action_dim = action_dim
        # Row i: the actions of step i's chunk within batch['action'] (LeRobot's select_target_actions_indices).
        rows = [torch.arange(i, i + config.chunk_size) for i in range(config.n_obs_steps)]
        self.register_buffer("target_indices", torch.stack(rows), persistent=False)
        self.register_buffer("vqvae_steps", torch.tensor(0, dtype=torch.long))
        self.register_load_state_dict_post_hook(self._after_load)

    # ---- phases ----------------------------------------------------------------------------------

    @property
    def vqvae(self) -> nn.Module:
        return self.action_head.vqvae_model

    @property
    def discretized(self) -> bool:
        return bool(self.vqvae.discretized.item())

    @property
    def needs_observations(self) -> bool:  # type: ignore[override]
        return self.discretized

    def vqvae_parameters(self) -> list[nn.Parameter]:
        """The VQ-VAE's encoder, decoder and residual VQ (LeRobot's ``vqvae_params``)."""
        return list(self.vqvae.parameters())

    def optim_groups(self) -> list[dict[str, Any]]:
        """The VQ-VAE's own group (lr 1e-3, wd 1e-4 by default, as LeRobot's VQ-BeT); always present, so
        the optimizer's groups keep their layout whether a run (or a resumed one) is in phase 1 or 2."""
        return [
            {
                "params": self.vqvae_parameters(),
                "lr": self.config.optimizer_vqvae_lr,
                "weight_decay": self.config.optimizer_vqvae_weight_decay,
            }
        ]

    def _freeze_vqvae(self) -> None:
        """After discretisation nothing in the VQ-VAE trains (LeRobot freezes the codebook; its encoder
        and decoder then only run under no_grad): requires_grad off for all of it, so nothing can move it."""
        for p in self.vqvae.parameters():
            if p.requires_grad:
                p.requires_grad_(False)
                p.grad = None

    def _after_load(self, module: nn.Module, incompatible_keys: Any) -> None:
        """load_state_dict post-hook (the children's buffers are loaded by then): a saved, discretised
        head reloads frozen."""
        if self.discretized:
            self.vqvae.vq_layer.freeze_codebook.fill_(True)
            self._freeze_vqvae()

    # ---- forward / loss --------------------------------------------------------------------------

    def _tokens(self, features: Tensor | None, state: Tensor | None) -> Tensor:
        token = features
        if self.state_proj is not None:
            s = self.state_proj(state)
            token = s if token is None else token + s
        return token

    def _head_output(self, features: Tensor | None, state: Tensor | None) -> dict[str, Tensor]:
        return self.action_head(self.gpt(self._tokens(features, state)))

    def forward(self, features: Tensor | None, state: Tensor | None) -> Tensor:
        if not self.discretized:
            logger.warning("visuo_normal head=vqbet: acting before the VQ-VAE is discretised (phase 1)")
        out = self._head_output(features, state)["predicted_action"]  # (B, T, chunk * A)
        b = out.shape[0]
        return out[:, -1].reshape(b, self.config.chunk_size, self.action_dim)

    def loss(
        self, features: Tensor | None, state: Tensor | None, batch: dict[str, Tensor], reduction: str = "mean"
    ) -> tuple[Tensor, dict[str, float]]:
        if reduction != "mean":
            raise ValueError(
                f"head='vqbet': LeRobot's VQ-BeT losses are batch means; got reduction={reduction!r}"
            )
        actions = batch[ACTION]
        n_actions = self.config.n_obs_steps + self.config.chunk_size - 1
        if actions.ndim != 3 or actions.shape[1:] != (n_actions, self.action_dim):
            raise ValueError(
                f"{ACTION}: head='vqbet' expected shape (B, n_obs_steps + chunk_size - 1 = {n_actions}, "
                f"{self.action_dim}) (action_delta_indices), got {tuple(actions.shape)}"
            )
        if not self.discretized:
            self.vqvae.optimized_steps = int(self.vqvae_steps)
            loss, n_codes, n_combinations, recon = self.action_head.discretize(
                self.config.vqbet_n_vqvae_training_steps, actions
            )
            self.vqvae_steps.fill_(self.vqvae.optimized_steps)
            return loss, {
                "vqvae_phase": 1.0,
                "n_different_codes": float(n_codes),
                "n_different_combinations": float(n_combinations),
                "recon_l1_error": float(recon),
            }
        # Frozen here, at the first policy step, not inside the last VQ-VAE step: that step's loss is still
        # to be back-propagated, and a leaf frozen after the graph was built would get no gradient.
        self._freeze_vqvae()
        out = self._head_output(features, state)
        target = actions[:, self.target_indices]  # (B, T, chunk, A)
        loss_dict = self.action_head.loss_fn(out, target, reduction="mean")
        loss = loss_dict.pop("loss")
        return loss, {"vqvae_phase": 0.0, **{k: float(v) for k, v in loss_dict.items()}}
