"""``lerobot-normals study`` configuration: a draccus dataclass with named presets.

Preset-able fields default to None and take the preset's value unless given on the command line, so
``--preset=quick --train.steps=100`` means "the quick preset, but 100 steps". A preset's ``study``
section sets top-level fields (``env``, ``scene``, ``placement``, ``clearance_mm``) the same way.

``env`` picks the sim (``grid.STUDY_ENVS``): the xArm insertion suite (every preset but the kitchen's), or
Franka Kitchen (``kitchen``, ``kitchen_quick``: the paper's Table 3, issue 19), whose grid is
``--grid.rows`` (``grid.KITCHEN_ROWS``: fusion + per-encoder pretraining method) x ``--grid.seeds``.
"""

from __future__ import annotations

import copy
import math
import typing
from dataclasses import dataclass, field, fields
from typing import Any

from lerobot_normals.devices import resolve_device
from lerobot_normals.study.grid import (
    CONDITIONS,
    IMAGE_FUSIONS,
    KITCHEN_CONDITION,
    KITCHEN_ROWS,
    STUDY_ENVS,
    TASKS,
)

__all__ = ["PRESETS", "StudyConfig", "coerce_policy_options", "DataOptions", "TrainOptions", "EvalOptions"]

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
    # paper's frozen ones, and the feature cache does not apply: 22-60 min of training per image cell on
    # the 2-core CPU (with its load), so the grid is tens of hours there (README "Results"); run it in pieces with
    # --max_hours, or on a GPU (--device=cuda).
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
    # The paper's Table 3 (issue 19): Franka Kitchen, frozen ResNet-18s pretrained per modality (DynaMo, BYOL)
    # under the VQ-BeT head (DynaMo's kitchen settings: observation window 10, one action per step, visual
    # features only, no state), score = tasks completed per rollout. The paper's data size (566 demos, here
    # the scripted expert's, ~240 frames each), >= 50 rollouts of 280 steps per row and seed, 3 seeds.
    # 128 px, not the paper's 224: on a CPU the render (15 vs 17 frames/s) costs about the same, but every
    # ResNet-18 pass in pretraining, feature caching and rollouts costs ~3x at 224 (224^2/128^2); pass
    # --data.image_size=224 on a GPU (--device=cuda). Not run yet. From the research note's rates on the 2-core VM (128 px,
    # under load): rendering ~136k demo frames ~4 h, and the 18 cells' 900 rollouts of up to 280 steps at
    # most 9.2 env steps/s (step + RGB + depth, before any policy) >= 7.6 h, besides 12 encoders' pretraining
    # and 18 trainings: days on that CPU. Run it in pieces with --max_hours, or on a GPU (--device=cuda).
    "kitchen": {
        "study": {"env": "franka_kitchen"},
        "grid": {"rows": list(KITCHEN_ROWS), "seeds": [0, 1, 2]},
        "data": {"episodes": 566, "image_size": 128},
        "train": {
            "steps": 40_000,
            "batch_size": 64,
            "log_freq": 500,
            "chunk_size": 1,
            "lr": 5.5e-5,
            "pretrain": "dynamo",
            "pretrain_steps": 5000,
            "pretrain_batch_size": 32,
            "pretrain_lr": 1e-4,
            "policy_options": {
                "head": "vqbet",
                "camera": "front",
                "use_state": False,
                "vqbet_n_vqvae_training_steps": 20_000,
            },
        },
        "eval": {"n_episodes": 50, "conditions": [KITCHEN_CONDITION], "batch_size": 10},
    },
    # Smoke test of the kitchen path (generate, per-modality pretraining, vqbet training, eval, report),
    # run by CI after make test (`make test-smoke`: tests/study/test_study_kitchen_quick.py, 99 CPU-s):
    # one demo at 32 px with the coarse robot meshes, a few steps of each, 2 rollouts of 6 steps; its
    # numbers mean nothing. Two rows: DynaMo RGB (rgb fusion) and late DynaMo RGB + BYOL normals, which share
    # the DynaMo RGB encoder.
    "kitchen_quick": {
        "study": {"env": "franka_kitchen"},
        "grid": {"rows": ["rgb_dynamo", "late_dynamo_byol"], "seeds": [0]},
        "data": {"episodes": 1, "image_size": 32, "robot_mesh_cell_mm": 10.0},
        "train": {
            "steps": 4,
            "batch_size": 4,
            "log_freq": 2,
            "chunk_size": 1,
            "lr": 5.5e-5,
            "pretrain": "dynamo",
            "pretrain_steps": 2,
            "pretrain_batch_size": 4,
            "pretrain_lr": 1e-4,
            # small SSL heads: a few steps check the wiring, not the method
            "pretrain_options": {
                "byol": {"hidden_dim": 64, "projection_dim": 32},
                "dynamo": {"dim": 24, "n_layers": 1, "n_heads": 2},
            },
            # no DataLoader processes: each spawned one imports LeRobot afresh (~14 CPU-s)
            "num_workers": 0,
            "policy_options": {
                "head": "vqbet",
                "camera": "front",
                "use_state": False,
                "vqbet_n_vqvae_training_steps": 2,
            },
        },
        "eval": {"n_episodes": 2, "conditions": [KITCHEN_CONDITION], "batch_size": 2, "episode_length": 6},
    },
    # `make demo`: a small real run (one task, rgb vs late, green-screen aug, held-out appearance), ~5 min on 2 idle cores.
    "demo": {
        "grid": {"tasks": ["plug_in_socket"], "fusions": ["rgb", "late"], "augs": [True], "seeds": [0]},
        "data": {"episodes": 20, "image_size": 64},
        "train": {"steps": 400, "batch_size": 16, "log_freq": 50},
        "eval": {"n_episodes": 20, "conditions": ["heldout"], "batch_size": 10},
    },
}


def coerce_policy_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """``options`` with every string given for a numeric ``visuo_normal`` field read as that number.

    The command line's ``--train.policy_options='{optimizer_lr_encoder: 1e-4}'`` reaches the study as the
    string ``'1e-4'`` (YAML 1.1, which draccus's parser follows, reads an exponent without a decimal point
    as a string), the ``vision`` preset's as the float ``0.0001``. Both train the same policy
    (lerobot-train parses the flag), so the study records, and compares with a finished cell's record, the
    number: else a cell trained from the command line is refused as "other settings" by the same study run
    from the preset. Other values pass unchanged; a string that is not a number of the field's type is an
    error naming the key.
    """
    if not options:
        return dict(options or {})
    from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import VisuoNormalConfig

    hints = typing.get_type_hints(VisuoNormalConfig)
    out = dict(options)
    for key, value in options.items():
        if not isinstance(value, str):
            continue
        kinds = {t for t in typing.get_args(hints.get(key)) or (hints.get(key),) if t in (int, float)}
        if not kinds:
            continue
        kind = int if kinds == {int} else float
        try:
            out[key] = kind(value)
        except ValueError:
            raise ValueError(
                f"train.policy_options: {key}={value!r} is not a number; visuo_normal's {key} takes "
                f"{'an int' if kind is int else 'a float'} (e.g. {key}: {kind(1)})"
            ) from None
    return out


@dataclass
class GridOptions:
    tasks: list[str] | None = None
    fusions: list[str] | None = None
    # False = no augmentation, True = green-screen data + background augmentation
    augs: list[bool] | None = None
    seeds: list[int] | None = None
    # the kitchen's rows (env franka_kitchen; grid.KITCHEN_ROWS), in place of tasks x fusions x augs
    rows: list[str] | None = None


@dataclass
class DataOptions:
    episodes: int | None = None
    image_size: int | None = None
    # franka_kitchen only: render the robot from meshes clustered in cells of this size (mm), in the demos
    # and at evaluation alike (None: the full meshes; 10 halves the render's cost, envs/franka_kitchen/meshes.py)
    robot_mesh_cell_mm: float | None = None


@dataclass
class TrainOptions:
    steps: int | None = None
    batch_size: int | None = None
    log_freq: int | None = None
    chunk_size: int | None = None  # None: the preset's, else 10 (the vqbet head: 1)
    lr: float | None = None  # None: the preset's, else 1e-4
    greenscreen_p: float = 0.5
    # DataLoader worker processes for lerobot-train: decoding the PNG frames, not the (cached) network,
    # is what a frozen-encoder step waits for on a CPU. Speed only: samples and their order are the same.
    num_workers: int | None = None  # None: the preset's, else 2
    # false: train the randomly initialised encoders end to end (at the policy's optimizer_lr_encoder,
    # settable with policy_options) instead of the paper's frozen ones; a result setting, as below
    freeze_encoder: bool | None = None  # None: the preset's, else True
    # self-supervised pretraining of every cell's encoders on its own demos before BC: "none" (the paper's
    # random init) or a registered method of `lerobot-normals pretrain` ("byol", "dynamo"), with its steps, batch,
    # learning rate and method options (e.g. '{augmentation: {crop_scale: [0.5, 1.0]}}'); a result setting
    # (each None: the preset's, else "none", 1000, 32, 3e-4). A kitchen row fixes its encoders' methods
    # itself (grid.KITCHEN_ROWS); the kitchen's --train.pretrain only switches pretraining on.
    pretrain: str | None = None
    pretrain_steps: int | None = None
    pretrain_batch_size: int | None = None
    pretrain_lr: float | None = None
    # per-modality methods over `pretrain` (modalities: rgb, normal, early), e.g. the paper's recipe, DynaMo for
    # RGB and BYOL for normals: --train.pretrain=byol --train.pretrain_by_modality='{rgb: dynamo}'
    pretrain_by_modality: dict[str, str] = field(default_factory=dict)
    # method options: keys naming a method hold that method's own, the others go to every method, e.g.
    # '{byol: {augmentation: {crop_p: 0.0, flip_p: 0.0}}, dynamo: {window: 3}}'
    pretrain_options: dict[str, Any] | None = None  # None: the preset's, else {}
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
    # test) | demo (`make demo`, ~5 min) | vision | kitchen (the paper's Table 3) | kitchen_quick (its CI test)
    preset: str = "full"
    # the sim (grid.STUDY_ENVS): xarm_insertion or franka_kitchen (None: the preset's, else xarm_insertion)
    env: str | None = None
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
    # reuse the records of results/<name>/study.json for cells with no trace in the work directory, if
    # it was made with the same settings (study/carry.py): a study goes on from its committed report on
    # another machine or after its work directory was lost. Off by default, so a fresh clone recomputes
    # what it reports (as `make demo` must) rather than copying the committed numbers; a --max_hours run
    # without it warns when the report holds cells it would redo (its report replaces that one)
    reuse_report: bool = False
    # torch device of every cell's pretraining, training and evaluation rollouts: "cpu" (the default: the
    # committed results and `make demo` are CPU numbers), "cuda", "cuda:N", "mps", or "auto" (LeRobot's
    # pick: a GPU when torch sees one, else the CPU), resolved here to the device used and refused when
    # it is not there. Not a result setting, like num_workers: it changes speed and the last bits of the
    # floating-point sums, not the samples or their order, so a finished cell is reused whatever device
    # made it. Each cell's training marker records its device and the report lists any that is not cpu.
    device: str = "cpu"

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
        recorded = pretrain_settings(self.train, self.row_methods())
        if self.env == "franka_kitchen":  # each row fixes its encoders' methods
            encoders = {pair for row in self.grid.rows for pair in KITCHEN_ROWS[row].methods}
        else:  # (an unknown fusion is refused with the grid, by expand_grid)
            encoders = {
                (modality, modality_method(recorded, modality))
                for fusion in self.grid.fusions
                for _, modality in FUSION_ENCODERS.get(fusion, ())
            }
        for modality, method in sorted(encoders):
            try:
                check_method_options(method, modality, method_options(recorded, method))
            except ValueError as err:
                raise ValueError(f"train.pretrain_options: {err}") from err

    def row_methods(self) -> list[str]:
        """The pretraining methods the kitchen rows fix (none for the xArm study)."""
        if self.env != "franka_kitchen":
            return []
        return sorted({method for row in self.grid.rows for _, method in KITCHEN_ROWS[row].methods})

    def _check_kitchen(self) -> None:
        """The kitchen's grid is rows x seeds on its one scene; the xArm-only settings are refused."""
        g = self.grid
        if not g.rows or not g.seeds:
            raise ValueError(
                f"env franka_kitchen: --grid.rows and --grid.seeds need at least one value each, got {g.rows} and "
                f"{g.seeds}; rows: {list(KITCHEN_ROWS)}"
            )
        bad = [r for r in g.rows if r not in KITCHEN_ROWS]
        if bad:
            raise ValueError(f"grid.rows: unknown kitchen row(s) {bad}; valid: {list(KITCHEN_ROWS)}")
        xarm_only = {
            "grid.tasks": g.tasks,
            "grid.fusions": g.fusions,
            "grid.augs": g.augs,
            "scene": self.scene,
            "placement": self.placement,
            "clearance_mm": self.clearance_mm,
        }
        given = [name for name, value in xarm_only.items() if value is not None]
        if given:
            raise ValueError(
                f"{given} apply to the xArm study only; the kitchen's grid is --grid.rows x --grid.seeds "
                f"(rows: {list(KITCHEN_ROWS)})"
            )
        if self.train.pretrain == "none" or self.train.pretrain_by_modality:
            raise ValueError(
                "env franka_kitchen: each kitchen row names its encoders' pretraining (grid.KITCHEN_ROWS), so "
                "--train.pretrain must name a method (it switches pretraining on) and "
                "--train.pretrain_by_modality must be empty"
            )
        if list(self.eval.conditions) != [KITCHEN_CONDITION]:
            raise ValueError(
                f"eval.conditions: the kitchen has one scene, condition {KITCHEN_CONDITION!r}; got "
                f"{self.eval.conditions}"
            )
        from lerobot_normals.envs.franka_kitchen.gym_env import check_image_size, check_robot_mesh_cell_mm

        try:
            check_image_size(self.data.image_size)
            check_robot_mesh_cell_mm(self.data.robot_mesh_cell_mm)
        except ValueError as err:
            raise ValueError(f"data.{err}") from None
        # the xArm grid's fields, so the code that reads them (settings, report) has values
        g.tasks, g.fusions, g.augs = (
            ["kitchen"],
            list(dict.fromkeys(KITCHEN_ROWS[r].fusion for r in g.rows)),
            [False],
        )

    def _check_numbers(self) -> None:
        """Counts, sizes, rates and seeds are in range before anything runs: a study given
        ``--eval.n_episodes=0`` or ``--train.lr=-1`` would otherwise start, and fail (or report 0/0) hours
        later in a step's log. Each error names the flag, the value and what it takes."""
        counts = {  # flag: (value, least value, what it counts)
            "data.episodes": (self.data.episodes, 1, "demos per dataset"),
            "train.steps": (self.train.steps, 1, "lerobot-train steps per cell"),
            "train.batch_size": (self.train.batch_size, 1, "frames per training batch"),
            "train.log_freq": (self.train.log_freq, 1, "steps between training log lines"),
            "train.chunk_size": (self.train.chunk_size, 1, "actions per predicted chunk"),
            "train.num_workers": (self.train.num_workers, 0, "DataLoader processes"),
            "eval.n_episodes": (self.eval.n_episodes, 1, "episodes per condition and seed"),
            "eval.batch_size": (self.eval.batch_size, 1, "environments stepped together"),
            "eval.episode_length": (self.eval.episode_length, 1, "env steps per episode; unset: the env's"),
        }
        counts.update(
            {f"grid.seeds[{i}]": (s, 0, "a training seed") for i, s in enumerate(self.grid.seeds or ())}
        )
        for flag, (value, least, what) in counts.items():
            if value is None and flag == "eval.episode_length":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"--{flag}={value!r}: must be an integer >= {least} ({what})")
        rates = {"train.lr": self.train.lr}
        if self.train.pretrain != "none":
            rates["train.pretrain_lr"] = self.train.pretrain_lr
        for flag, value in rates.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"--{flag}={value!r}: must be a finite learning rate > 0")
        p = self.train.greenscreen_p
        if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
            raise ValueError(f"--train.greenscreen_p={p!r}: must be a probability in [0, 1]")
        h = self.max_hours
        if h is not None and not (math.isfinite(h) and h >= 0):
            raise ValueError(
                f"--max_hours={h!r}: must be >= 0 hours (0 only writes the report of the finished cells)"
            )
        if self.env != "franka_kitchen":  # the kitchen's image size is checked with its other settings
            from lerobot_normals.envs.xarm_insertion.fisheye import MAX_IMAGE_SIZE, MIN_IMAGE_SIZE

            size = self.data.image_size
            if (
                isinstance(size, bool)
                or not isinstance(size, int)
                or not MIN_IMAGE_SIZE <= size <= MAX_IMAGE_SIZE
            ):
                raise ValueError(
                    f"--data.image_size={size!r}: the xArm sim's wrist fisheye takes {MIN_IMAGE_SIZE} to "
                    f"{MAX_IMAGE_SIZE} pixels"
                )

    def __post_init__(self) -> None:
        self.device = resolve_device(self.device)
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; valid presets are {list(PRESETS)}")
        for section, values in PRESETS[self.preset].items():
            opts = self if section == "study" else getattr(self, section)
            for f in fields(opts):
                if getattr(opts, f.name) is None and f.name in values:
                    setattr(opts, f.name, copy.deepcopy(values[f.name]))
        # fields a preset may set but none did: their defaults
        for opts, name, default in (
            (self, "env", "xarm_insertion"),
            (self.train, "chunk_size", 10),
            (self.train, "lr", 1e-4),
            (self.train, "pretrain", "none"),
            (self.train, "pretrain_steps", 1000),
            (self.train, "pretrain_batch_size", 32),
            (self.train, "pretrain_lr", 3e-4),
            (self.train, "num_workers", 2),
            (self.train, "pretrain_options", {}),
        ):
            if getattr(opts, name) is None:
                setattr(opts, name, default)
        if self.env not in STUDY_ENVS:
            raise ValueError(f"unknown env {self.env!r}; valid envs are {list(STUDY_ENVS)}")
        if self.env == "franka_kitchen":
            self._check_kitchen()
        elif self.grid.rows:
            raise ValueError(
                f"grid.rows={self.grid.rows} are kitchen rows; they need --env=franka_kitchen (e.g. "
                "--preset=kitchen), the xArm grid is --grid.tasks x --grid.fusions x --grid.augs"
            )
        elif self.data.robot_mesh_cell_mm is not None:
            raise ValueError("data.robot_mesh_cell_mm applies to --env=franka_kitchen only")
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
        self._check_numbers()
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
            self.train.policy_options = coerce_policy_options(self.train.policy_options)
        bad = [c for c in self.eval.conditions if c not in CONDITIONS]
        if bad:
            raise ValueError(f"unknown eval condition(s) {bad}; valid: {list(CONDITIONS)}")
