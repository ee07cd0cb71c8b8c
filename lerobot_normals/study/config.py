"""``lerobot-normals study`` configuration: a draccus dataclass with named presets.

Preset-able fields default to None and take the preset's value unless given on the command line, so
``--preset=quick --train.steps=100`` means "the quick preset, but 100 steps". A preset's ``study``
section sets top-level fields (``scene``, ``placement``, ``clearance_mm``) the same way.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from typing import Any

from lerobot_normals.study.grid import CONDITIONS, IMAGE_FUSIONS, TASKS

__all__ = ["PRESETS", "StudyConfig", "DataOptions", "TrainOptions", "EvalOptions"]

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # The full study: the paper's grid and more (late and normal-only fusion, every condition, 3 seeds).
    "full": {
        "grid": {
            "tasks": list(TASKS),
            "fusions": list(IMAGE_FUSIONS),
            "augs": [False, True],
            "seeds": [0, 1, 2],
        },
        "data": {"episodes": 50, "image_size": 128},
        "train": {"steps": 20_000, "batch_size": 32, "log_freq": 200},
        "eval": {"n_episodes": 50, "conditions": list(CONDITIONS), "batch_size": 1},
    },
    # CI smoke test of the whole pipeline (data, aug, train, eval, report); its numbers mean nothing. One
    # late-fusion cell: it has both trunks (RGB and normals, the live depth->normals step, the green-screen
    # step), so an rgb cell beside it would only rerun a subset of the same pipeline (issue 23).
    "quick": {
        "grid": {"tasks": ["plug_in_socket"], "fusions": ["late"], "augs": [True], "seeds": [0]},
        "data": {"episodes": 2, "image_size": 64},
        "train": {"steps": 20, "batch_size": 4, "log_freq": 10},
        "eval": {"n_episodes": 2, "conditions": ["heldout"], "batch_size": 1},
    },
    # The paper's comparison at the paper's data size, sized for a CPU: its rows (rgb vs early fusion, with
    # and without aug), 3 tasks, 3 seeds, 50 demos, 50 episodes per condition and seed (~3.3 h on 2 cores;
    # run it in pieces with --max_hours, finished cells are kept).
    "paper": {
        "grid": {
            "tasks": list(TASKS),
            "fusions": ["rgb", "early"],
            "augs": [False, True],
            "seeds": [0, 1, 2],
        },
        "data": {"episodes": 50, "image_size": 64},
        "train": {"steps": 1000, "batch_size": 16, "log_freq": 100},
        "eval": {"n_episodes": 50, "conditions": ["train", "heldout", "geometry_shift"], "batch_size": 10},
    },
    # The vision regime (issue 18): one fixed training scene, as the paper's lab (held-out backgrounds are
    # then new to every row), the fixture's pose drawn anew in every demo and episode over +-30 mm (yaw,
    # tilt too) with the start pose around its nominal pose, so only the wrist image can locate it (a
    # blind policy: 4% in a randomised scene), a 3 mm opening, the geometry shift beyond the training
    # range, and the blind (state-only) baseline beside the paper's fusions. Sized by the pilots in
    # results/README.md: frozen random encoders stayed at 2-12% whatever their pooling, an encoder trained
    # end to end reached 30% with 50 demos and 3000 steps, and with 200 demos and 6000 steps (stage-2
    # keypoints, 4 px random shift, encoder lr 1e-4) rgb 72% and normal-only 70% against the blind 6%. So the encoders train here, unlike the
    # paper's frozen ones, and the feature cache does not apply: ~35-45 min of training per image cell on
    # the 2-core CPU, so the grid is tens of hours there (README "Results"); run it in pieces with
    # --max_hours, or on a GPU.
    "vision": {
        "study": {"scene": "fixed", "placement": "wide", "clearance_mm": 3.0},
        "grid": {
            "tasks": ["plug_in_socket", "usb_insertion"],
            "fusions": ["rgb", "early", "late", "normal", "none"],
            "augs": [False, True],
            "seeds": [0, 1, 2],
        },
        "data": {"episodes": 200, "image_size": 64},
        "train": {
            "steps": 6000,
            "batch_size": 16,
            "log_freq": 100,
            "freeze_encoder": False,
            "policy_options": {
                "pooling": "spatial_softmax",
                "spatial_layer": 2,
                "random_shift_pad": 4,
                "optimizer_lr_encoder": 1e-4,
            },
        },
        "eval": {"n_episodes": 50, "conditions": list(CONDITIONS), "batch_size": 10},
    },
    # `make demo`: a small real run (one task, rgb vs late, green-screen aug, held-out appearance), ~5 min on 2 idle cores.
    "demo": {
        "grid": {"tasks": ["plug_in_socket"], "fusions": ["rgb", "late"], "augs": [True], "seeds": [0]},
        "data": {"episodes": 20, "image_size": 64},
        "train": {"steps": 400, "batch_size": 16, "log_freq": 50},
        "eval": {"n_episodes": 20, "conditions": ["heldout"], "batch_size": 10},
    },
}


@dataclass
class GridOptions:
    tasks: list[str] | None = None
    fusions: list[str] | None = None
    # False = no augmentation, True = green-screen data + background augmentation
    augs: list[bool] | None = None
    seeds: list[int] | None = None


@dataclass
class DataOptions:
    episodes: int | None = None
    image_size: int | None = None


@dataclass
class TrainOptions:
    steps: int | None = None
    batch_size: int | None = None
    log_freq: int | None = None
    chunk_size: int = 10
    lr: float = 1e-4
    greenscreen_p: float = 0.5
    # DataLoader worker processes for lerobot-train: decoding the PNG frames, not the (cached) network,
    # is what a frozen-encoder step waits for on a CPU. Speed only: samples and their order are the same.
    num_workers: int = 2
    # false: train the randomly initialised encoders end to end (at the policy's optimizer_lr_encoder,
    # settable with policy_options) instead of the paper's frozen ones; a result setting, as below
    freeze_encoder: bool | None = None  # None: the preset's, else True
    # self-supervised pretraining of every cell's encoders on its own demos before BC: "none" (the paper's
    # random init) or a registered method of `lerobot-normals pretrain` ("byol", "dynamo"), with its steps, batch,
    # learning rate and method options (e.g. '{augmentation: {crop_scale: [0.5, 1.0]}}'); a result setting
    pretrain: str = "none"
    pretrain_steps: int = 1000
    pretrain_batch_size: int = 32
    pretrain_lr: float = 3e-4
    # per-modality methods over `pretrain` (modalities: rgb, normal, early), e.g. the paper's recipe, DynaMo for
    # RGB and BYOL for normals: --train.pretrain=byol --train.pretrain_by_modality='{rgb: dynamo}'
    pretrain_by_modality: dict[str, str] = field(default_factory=dict)
    # method options: keys naming a method hold that method's own, the others go to every method, e.g.
    # '{byol: {augmentation: {crop_p: 0.0, flip_p: 0.0}}, dynamo: {window: 3}}'
    pretrain_options: dict[str, Any] = field(default_factory=dict)
    # actions executed from each predicted chunk before the policy looks again (None: the whole chunk,
    # chunk_size, open loop); fewer closes the visual loop more often at the cost of more policy calls
    n_action_steps: int | None = None
    # extra lerobot-train policy flags of the visuo_normal cells, e.g. --train.policy_options='{n_layers: 2,
    # dim_feedforward: 512}' (a result setting: cells trained with other options are never reused). The ACT
    # rows (fusions act, act_normal) take none of these, nor freeze_encoder, pretrain or greenscreen_p:
    # they train LeRobot's ACT at its defaults with a random-init backbone, end to end (see study.train)
    policy_options: dict[str, Any] | None = None  # None: the preset's, else {}


@dataclass
class EvalOptions:
    n_episodes: int | None = None
    conditions: list[str] | None = None
    batch_size: int | None = None
    episode_length: int | None = None  # None: the env's default (60 steps = 10 s)


@dataclass
class StudyConfig:
    # full (the paper's grid and more) | paper (its rows at its data size, CPU-sized) | quick (CI smoke
    # test) | demo (`make demo`, ~5 min)
    preset: str = "full"
    # results/<name>/ gets the report; defaults to the preset's name
    name: str | None = None
    results_root: str = "results"
    # big artefacts (datasets, checkpoints, eval logs); default outputs/study/<name>
    work_dir: str | None = None
    # normal estimator for train and eval normals, run live by the policy: "depth" (the wrist camera's
    # rendered depth, the default) or a learned RGB estimator of the registry ("dsine", "marigold"), which
    # needs its weights available offline and is far slower on a CPU
    estimator: str = "depth"
    estimator_options: dict[str, Any] = field(default_factory=dict)
    # the training scene: "randomized" (textures, colours and lights drawn anew each episode) or
    # "fixed" (one draw in every episode, as the paper's lab); held-out backgrounds are the same for both
    scene: str | None = None  # None: the preset's, else "randomized"
    # the fixture's pose (grid.PLACEMENTS): "nominal" (the same in every demo and condition but
    # geometry_shift, so the robot state alone can tell where it is), "varied" (drawn from the geometry-
    # shift range in every demo and condition, the start box following it), "varied_beyond" (the same
    # range, the start around the nominal pose, the geometry shift beyond the range) or "wide" (that with
    # the offset range at +-30 mm)
    placement: str | None = None  # None: the preset's, else "nominal"
    # the task's opening: gap between the held object and its fixture's opening, per side, in mm (None: each
    # task's own, 0.9 plug / 0.5 USB / 1.12 card, unless the preset sets one); demos and every condition use it
    clearance_mm: float | None = None
    grid: GridOptions = field(default_factory=GridOptions)
    data: DataOptions = field(default_factory=DataOptions)
    train: TrainOptions = field(default_factory=TrainOptions)
    eval: EvalOptions = field(default_factory=EvalOptions)
    # stop at the first failing cell (default: log it, go on, and report the cells that finished)
    fail_fast: bool = False
    # start no new cell after this many hours: the report then covers the finished cells and lists the
    # others as not run; rerun the same command to go on (finished cells are never redone)
    max_hours: float | None = None

    def _check_pretrain_methods(self) -> None:
        """Every per-modality method is registered, and every method the grid runs takes its options."""
        from lerobot_normals.ssl.methods import SSL_METHODS, check_method_options
        from lerobot_normals.ssl.views import MODALITIES
        from lerobot_normals.study.pretrain import (
            FUSION_ENCODERS,
            method_options,
            modality_method,
            pretrain_settings,
        )

        for modality, method in self.train.pretrain_by_modality.items():
            if modality not in MODALITIES:
                raise ValueError(
                    f"train.pretrain_by_modality: unknown modality {modality!r}; valid: {list(MODALITIES)}"
                )
            if method not in SSL_METHODS:
                raise ValueError(
                    f"train.pretrain_by_modality: unknown method {method!r} for {modality!r}; valid: "
                    f"{sorted(SSL_METHODS)}"
                )
        recorded = pretrain_settings(self.train)
        # (an unknown fusion is refused with the grid, by expand_grid)
        encoders = {
            modality for fusion in self.grid.fusions for _, modality in FUSION_ENCODERS.get(fusion, ())
        }
        for modality in sorted(encoders):
            method = modality_method(recorded, modality)
            try:
                check_method_options(method, modality, method_options(recorded, method))
            except ValueError as err:
                raise ValueError(f"train.pretrain_options: {err}") from err

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; valid presets are {list(PRESETS)}")
        for section, values in PRESETS[self.preset].items():
            opts = self if section == "study" else getattr(self, section)
            for f in fields(opts):
                if getattr(opts, f.name) is None and f.name in values:
                    setattr(opts, f.name, copy.deepcopy(values[f.name]))
        # fields a preset may set but none did: their defaults
        if self.placement is None:
            self.placement = "nominal"
        if self.scene is None:
            self.scene = "randomized"
        if self.train.freeze_encoder is None:
            self.train.freeze_encoder = True
        if self.train.policy_options is None:
            self.train.policy_options = {}
        if self.name is None:
            self.name = self.preset
        if self.work_dir is None:
            self.work_dir = f"outputs/study/{self.name}"
        from lerobot_normals.normals.estimators import ESTIMATOR_REGISTRY
        from lerobot_normals.study.grid import check_placement, check_scene

        check_scene(self.scene)
        check_placement(self.placement)
        if self.clearance_mm is not None:
            from lerobot_normals.envs.xarm_insertion.tasks import get_task

            for task in self.grid.tasks or ():
                try:
                    get_task(task, self.clearance_mm / 1000.0)
                except ValueError as err:
                    raise ValueError(f"clearance_mm={self.clearance_mm}: {err}") from err
        n_act = self.train.n_action_steps
        if n_act is not None and not 1 <= n_act <= self.train.chunk_size:
            raise ValueError(
                f"train.n_action_steps must be in [1, train.chunk_size={self.train.chunk_size}], got {n_act}"
            )

        if self.train.pretrain != "none":
            from lerobot_normals.ssl.methods import SSL_METHODS

            if self.train.pretrain not in SSL_METHODS:
                raise ValueError(
                    f"train.pretrain: unknown method {self.train.pretrain!r}; valid: "
                    f"{['none', *sorted(SSL_METHODS)]}"
                )
            if self.train.pretrain_steps < 1 or self.train.pretrain_batch_size < 2:
                raise ValueError(
                    "train.pretrain_steps must be >= 1 and train.pretrain_batch_size >= 2, got "
                    f"{self.train.pretrain_steps} and {self.train.pretrain_batch_size}"
                )
            self._check_pretrain_methods()
        elif self.train.pretrain_by_modality:
            raise ValueError(
                f"train.pretrain_by_modality={self.train.pretrain_by_modality} needs --train.pretrain "
                "(the method of the other encoders), got 'none'"
            )
        if self.estimator not in ESTIMATOR_REGISTRY:
            raise ValueError(
                f"unknown estimator {self.estimator!r}; registered: {sorted(ESTIMATOR_REGISTRY)}"
            )
        if self.train.policy_options:
            from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

            known = {f.name for f in fields(VisuoNormalConfig)}
            unknown = sorted(set(self.train.policy_options) - known)
            if unknown:
                raise ValueError(
                    f"train.policy_options: {unknown} are not visuo_normal options; "
                    f"see `lerobot-train --policy.type=visuo_normal --help`"
                )
        bad = [c for c in self.eval.conditions if c not in CONDITIONS]
        if bad:
            raise ValueError(f"unknown eval condition(s) {bad}; valid: {list(CONDITIONS)}")
