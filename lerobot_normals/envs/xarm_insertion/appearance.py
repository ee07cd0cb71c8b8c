"""Appearance variation: textures, colours and lighting of the non-task surfaces, never geometry.

Why a bank of textures baked into the model: MuJoCo uploads textures once per render context, so
switching a material's texture id and colour at reset costs nothing and keeps every sim instance's
geometry byte-identical across appearance sets. Four sets:

- ``train``: the texture/colour/lighting distribution policies are trained on, drawn anew each episode
  (domain randomisation);
- ``fixed``: one draw of the ``train`` distribution, the same in every episode: a single lab scene, as
  the paper's real robot was trained in;
- ``heldout``: disjoint texture patterns, colour hues and light tints, never seen in training;
- ``greenscreen``: every background surface uniform key green (``KEY_GREEN_RGB``), plus a background mask
  (from the segmentation render) so the green can be keyed exactly.

"Background" here is everything that is not the robot, the held object or the fixture: table, panel,
wall, floor and the optional distractors.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_normals.constants import KEY_GREEN_RGB

__all__ = [
    "APPEARANCES",
    "FIXED_SCENE_SEED",
    "BACKGROUND_SURFACES",
    "texture_assets_xml",
    "AppearanceRandomizer",
    "check_appearance",
]

APPEARANCES: tuple[str, ...] = ("train", "fixed", "heldout", "greenscreen")
#: seed of the one ``train``-distribution draw that the ``fixed`` appearance shows in every episode
FIXED_SCENE_SEED = 0
#: material names of the randomised background surfaces, as declared by the scene builder
BACKGROUND_SURFACES: tuple[str, ...] = ("table", "panel", "wall", "floor", "distractor")

# Texture bank: (builtin, mark, random) per entry. train and heldout use different builtin patterns.
_TRAIN_TEXTURES = (
    ("checker", "none", 0.0),
    ("flat", "edge", 0.0),
    ("gradient", "none", 0.0),
    ("flat", "random", 0.08),
)
_HELDOUT_TEXTURES = (
    ("checker", "cross", 0.0),
    ("flat", "random", 0.35),
    ("gradient", "cross", 0.0),
    ("checker", "random", 0.2),
)
# Disjoint hue intervals (fractions of the colour wheel) and light tints.
_TRAIN_HUES = ((0.0, 0.12), (0.45, 0.62))
_HELDOUT_HUES = ((0.18, 0.36), (0.70, 0.92))


def check_appearance(appearance: str) -> str:
    if appearance not in APPEARANCES:
        raise ValueError(f"unknown appearance {appearance!r}; valid appearances are {list(APPEARANCES)}")
    return appearance


def _texture_xml(prefix: str, entries: tuple[tuple[str, str, float], ...], size: int = 64) -> list[str]:
    out = []
    for i, (builtin, mark, rnd) in enumerate(entries):
        # rgb1/rgb2 are greys: colour comes from the material rgba, which multiplies the texture
        out.append(
            f'<texture name="{prefix}{i}" type="2d" builtin="{builtin}" width="{size}" height="{size}" '
            f'rgb1="1 1 1" rgb2="0.55 0.55 0.55" mark="{mark}" markrgb="0.3 0.3 0.3" random="{rnd}"/>'
        )
    return out


def texture_assets_xml() -> str:
    """The texture bank plus one material per background surface (to be put inside ``<asset>``)."""
    lines = _texture_xml("tex_train_", _TRAIN_TEXTURES) + _texture_xml("tex_heldout_", _HELDOUT_TEXTURES)
    for surface in BACKGROUND_SURFACES:
        lines.append(
            f'<material name="mat_{surface}" texture="tex_train_0" texrepeat="4 4" texuniform="true" rgba="0.7 0.7 0.7 1"/>'
        )
    return "\n".join(lines)


@dataclass
class _Handles:
    materials: dict[str, int]
    textures: dict[str, list[int]]
    background_geoms: np.ndarray


class AppearanceRandomizer:
    """Applies one appearance sample to a compiled model (materials, lights); geometry is untouched."""

    def __init__(self, model: mujoco.MjModel, appearance: str) -> None:
        self.appearance = check_appearance(appearance)
        self.model = model
        mats = {
            s: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, f"mat_{s}") for s in BACKGROUND_SURFACES
        }
        texs = {
            split: [
                mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, f"tex_{split}_{i}")
                for i in range(len(_TRAIN_TEXTURES if split == "train" else _HELDOUT_TEXTURES))
            ]
            for split in ("train", "heldout")
        }
        bg = [g for g in range(model.ngeom) if int(model.geom_matid[g]) in set(mats.values())]
        self._h = _Handles(mats, texs, np.array(sorted(bg), dtype=np.int32))
        self._light_base_pos = model.light_pos.copy()

    @property
    def background_geoms(self) -> np.ndarray:
        """Geom ids of the background surfaces (for the green-screen mask)."""
        return self._h.background_geoms

    def apply(self, rng: np.random.Generator) -> None:
        m, h = self.model, self._h
        if self.appearance == "fixed":  # the episode's stream is ignored: every episode shows one scene
            rng = np.random.default_rng(FIXED_SCENE_SEED)
        split = "heldout" if self.appearance == "heldout" else "train"
        hues = _HELDOUT_HUES if split == "heldout" else _TRAIN_HUES
        rgb_role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
        for mat in h.materials.values():
            if self.appearance == "greenscreen":
                m.mat_texid[mat, rgb_role] = -1
                m.mat_rgba[mat] = (*(c / 255.0 for c in KEY_GREEN_RGB), 1.0)
                m.mat_specular[mat] = 0.0
                m.mat_shininess[mat] = 0.0
                continue
            lo, hi = hues[int(rng.integers(len(hues)))]
            hue = rng.uniform(lo, hi)
            sat = rng.uniform(0.15, 0.7) if split == "train" else rng.uniform(0.4, 0.9)
            val = rng.uniform(0.35, 0.9)
            m.mat_rgba[mat] = (*colorsys.hsv_to_rgb(hue, sat, val), 1.0)
            m.mat_texid[mat, rgb_role] = int(rng.choice(h.textures[split]))
            rep = float(rng.uniform(4.0, 16.0))  # texture repeats per metre
            m.mat_texrepeat[mat] = (rep, rep)
            m.mat_specular[mat] = rng.uniform(0.0, 0.4)
            m.mat_shininess[mat] = rng.uniform(0.0, 0.5)
        # lighting: intensity, direction jitter and colour tint (warm/cool tints only in heldout)
        for i in range(m.nlight):
            level = rng.uniform(0.35, 0.75) if split == "train" else rng.uniform(0.55, 0.95)
            if split == "heldout":
                tint = np.array([1.0, rng.uniform(0.75, 0.9), rng.uniform(0.55, 0.75)])
                if rng.random() < 0.5:
                    tint = tint[::-1]
            else:
                tint = rng.uniform(0.93, 1.0, size=3)
            m.light_diffuse[i] = level * tint
            m.light_specular[i] = 0.1 * level
            m.light_pos[i] = self._light_base_pos[i] + rng.uniform(-0.4, 0.4, size=3) * np.array([1, 1, 0.3])
        amb = rng.uniform(0.15, 0.35) if split == "train" else rng.uniform(0.3, 0.45)
        m.vis.headlight.ambient[:] = amb
        m.vis.headlight.diffuse[:] = rng.uniform(0.2, 0.4)
