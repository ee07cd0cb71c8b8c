"""Training step: one policy per cell, through LeRobot's ``lerobot-train``.

Each cell trains in its own subprocess (:mod:`.worker`), so memory is released between cells and a
killed run resumes from its last LeRobot checkpoint (``--resume=true``) instead of starting over.

Most cells train ``visuo_normal`` (:func:`train_argv`). The ACT rows (``grid.ACT_FUSIONS``) train LeRobot's
own ACT (:func:`act_train_argv`) with the study's steps, batch, seed, chunk (``chunk_size``,
``n_action_steps``) and learning rate (``optimizer_lr`` and, as ACT's defaults keep them equal,
``optimizer_lr_backbone``), from a random-init ResNet-18 (``pretrained_backbone_weights=null``: the
study's encoders start random too, and offline there are no ImageNet weights) trained end to end, ACT's
other settings at LeRobot's defaults. The study's visuo_normal-only settings (``freeze_encoder``,
``pretrain``, ``policy_options``, ``greenscreen_p``) do not apply to them. ``--policy.input_features``
names exactly what each row sees (LeRobot 0.6 would otherwise hand ACT every image feature, depth and
``observation.normal`` included): the wrist RGB and the state, and for ``act_normal`` the wrist normal
image (:func:`lerobot_normals.study.data.ensure_normal_images`). After training, the ``act_normal``
checkpoint gets the live ``normal_estimation`` step in its saved preprocessor
(:func:`add_live_normal_images`), so ``lerobot-eval`` makes the normal image from the env's depth, as
annotate made it from the recorded depth.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path

from lerobot_normals.geometry.pose import STATE_CONVENTION
from lerobot_normals.study.config import coerce_policy_options
from lerobot_normals.study.grid import ACT_FUSIONS, NORMAL_FUSIONS, Cell
from lerobot_normals.study.markers import is_done, read_marker, write_marker
from lerobot_normals.study.pretrain import encoder_flags, ensure_pretrained
from lerobot_normals.study.subproc import python_module_cmd, run_logged, source_commit

__all__ = [
    "TrainSettings",
    "train_argv",
    "act_train_argv",
    "act_input_features",
    "add_live_normal_images",
    "ensure_trained",
    "will_pretrain",
    "policy_head",
    "CAMERA_CONVENTION",
]

logger = logging.getLogger(__name__)

#: The study's normals: the camera model recorded with the data (generate writes the sim's equidistant
#: fisheye into info.camera), read by the policy (``set_dataset_feature_metadata``) and saved with it.
CAMERA_CONVENTION = "the camera recorded with the data (the sim's equidistant fisheye, exact back-projection)"

#: The ``visuo_normal`` fields that size the transformer head.
HEAD_FIELDS = ("dim_model", "n_heads", "n_layers", "dim_feedforward", "dropout", "action_head_hidden_dim")

#: The head every cell trained before the study recorded it used (the policy's defaults until then).
LEGACY_HEAD = {
    "dim_model": 256,
    "n_heads": 4,
    "n_layers": 4,
    "dim_feedforward": 1024,
    "dropout": 0.1,
    "action_head_hidden_dim": 256,
}


def policy_head(policy_options: dict | None = None, defaults: dict | None = None) -> dict:
    """The head a cell trains: ``defaults`` (the policy's current ones if None) with ``policy_options`` on top.

    Recorded with each cell, so a change of the policy's defaults is never mistaken for the same setting.
    """
    if defaults is None:
        from lerobot_normals.policies.visuo_normal.configuration_visuo_normal import (
            HEAD_DEFAULTS,
            VisuoNormalConfig,
        )

        # fields the policy leaves None (e.g. dropout) take the chosen head's default, as its config does
        by_head = HEAD_DEFAULTS[(policy_options or {}).get("head", "transformer")]
        defaults = {
            f.name: by_head.get(f.name) if f.default is None else f.default
            for f in fields(VisuoNormalConfig)
            if f.name in HEAD_FIELDS
        }
    options = policy_options or {}
    return {k: options.get(k, defaults[k]) for k in HEAD_FIELDS}


@dataclass
class TrainSettings:
    steps: int
    batch_size: int
    chunk_size: int = 10
    log_freq: int = 50
    lr: float = 1e-4
    # probability that a training frame's green background is replaced (augmented rows only)
    greenscreen_p: float = 0.5
    # normal estimator used for train and eval normals ("depth": from the wrist camera's depth)
    estimator: str = "depth"
    estimator_options: dict | None = None
    image_size: int = 128
    # the sim's state encoding: cells trained on data with another encoding are never reused
    state_convention: str = STATE_CONVENTION
    # how the policy's live estimator back-projects the wrist depth (cells that did not record it used
    # the pinhole approximation)
    camera_convention: str = CAMERA_CONVENTION
    # extra `--policy.<key>=<value>` flags for lerobot-train (head size, history, ...), e.g. for ablations
    policy_options: dict | None = None
    # the transformer head the cell trains (policy defaults with policy_options on top)
    head: dict | None = None
    # the training scene (grid.SCENES): its demos, and the scene the cell's evaluation calls "train"
    scene: str = "randomized"
    # the fixture placement (grid.PLACEMENTS) of its demos and evaluation
    placement: str = "nominal"
    # False trains the randomly initialised ResNet-18s end to end (at the policy's optimizer_lr_encoder)
    # instead of the paper's frozen ones
    freeze_encoder: bool = True
    # self-supervised pretraining of the cell's encoders before BC (None: the paper's random init), e.g.
    # {"method": "byol", "steps": 1000, "batch_size": 32, "lr": 3e-4, "method_options": {}}
    pretrain: dict | None = None
    # actions executed from each predicted chunk before the policy looks again (None: the whole chunk)
    n_action_steps: int | None = None
    # the task's opening, per side, in mm (None: the task's own); the demos and every evaluation use it
    clearance_mm: float | None = None

    def __post_init__(self) -> None:
        if self.head is None:
            self.head = policy_head(self.policy_options)

    def matches(self, recorded: dict) -> bool:
        """Whether a finished cell's recorded settings are these.

        A field added after the cell was trained counts at its default (new fields default to the old
        behaviour), except the state encoding (a cell that did not record it used the raw angles) and
        the head (one that did not record it used the policy's defaults of the time).
        """
        if recorded.get("policy_options"):
            # a cell trained from the command line recorded '1e-4' where the preset gives 0.0001
            recorded = {**recorded, "policy_options": coerce_policy_options(recorded["policy_options"])}
        filled = {
            "state_convention": LEGACY_STATE_CONVENTION,
            "camera_convention": LEGACY_CAMERA_CONVENTION,
            "head": policy_head(recorded.get("policy_options"), LEGACY_HEAD),
        }
        filled.update(
            {f.name: f.default for f in fields(self) if f.default is not MISSING and f.name not in filled}
        )
        return {**filled, **recorded} == asdict(self)


#: What cells trained before the state encoding was recorded used.
LEGACY_STATE_CONVENTION = "raw controller rpy in [-pi, pi)"
#: What cells trained before it used: the fisheye's 3x3 matrix as a pinhole (about 10 degrees off on average).
LEGACY_CAMERA_CONVENTION = "pinhole back-projection with the fisheye's 3x3 matrix"

#: Policy flags the study sets from the cell itself: ``policy_options`` may not override them.
STUDY_POLICY_FLAGS = frozenset(
    {
        "type",
        "fusion",
        "device",
        "push_to_hub",
        "encoder_init",
        "freeze_encoder",
        "chunk_size",
        "n_action_steps",
        "optimizer_lr",
        "feature_cache",
        "normal_estimator",
        "normal_estimator_depth_unit",
        "normal_estimator_intrinsics",
        "normal_estimator_options",
        "greenscreen_p",
        "greenscreen_backgrounds",
        "normal_estimator_camera_model",
        "normal_estimator_distortion",
        "normal_estimator_fovy_deg",
        "rgb_encoder_path",
        "normal_encoder_path",
    }
)


def _flag_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    return str(value)


def train_argv(
    cell: Cell,
    dataset_root: str | Path,
    out_dir: str | Path,
    s: TrainSettings,
    num_workers: int = 0,
    encoder_paths: dict[str, Path] | None = None,
    device: str = "cpu",
) -> list[str]:
    """The ``lerobot-train`` flags of one cell (on ``device``, offline, no Hub push).

    ``num_workers`` (DataLoader processes) and ``device`` (the study's ``--device``) change speed only,
    not the samples or their order, so they are not among the settings a finished cell is checked
    against. ``encoder_paths`` ({policy path field: file}) loads pretrained encoders; without it they are
    randomly initialised.
    """
    if cell.fusion in ACT_FUSIONS:
        raise ValueError(f"train_argv: {cell.id} is an ACT row; its flags are act_train_argv's")
    uses_normals = cell.fusion in NORMAL_FUSIONS
    argv = [
        "--policy.type=visuo_normal",
        f"--policy.fusion={cell.fusion}",
        f"--policy.device={device}",
        "--policy.push_to_hub=false",
        *(encoder_flags(encoder_paths) if encoder_paths else ["--policy.encoder_init=random"]),
        f"--policy.freeze_encoder={_flag_value(s.freeze_encoder)}",
        f"--policy.chunk_size={s.chunk_size}",
        f"--policy.n_action_steps={s.chunk_size if s.n_action_steps is None else s.n_action_steps}",
        f"--policy.optimizer_lr={s.lr}",
        # augmented batches differ every epoch and a trained encoder changes every step, so cached
        # features would be stale
        f"--policy.feature_cache={'false' if cell.aug or not s.freeze_encoder else 'true'}",
        *_common_flags(cell, dataset_root, out_dir, s, num_workers),
    ]
    if uses_normals:
        argv += [
            f"--policy.normal_estimator={s.estimator}",
            "--policy.normal_estimator_depth_unit=mm",  # LeRobot datasets read depth in mm
            # no intrinsics: the policy takes the camera recorded with the data (CAMERA_CONVENTION)
        ]
        if s.estimator_options:
            argv.append(f"--policy.normal_estimator_options={json.dumps(s.estimator_options)}")
    for key, value in (s.policy_options or {}).items():
        if key in STUDY_POLICY_FLAGS:
            raise ValueError(
                f"train.policy_options: --policy.{key} is set by the study itself (from the cell or "
                f"another --train/--estimator option); the options it takes are any others"
            )
        argv.append(f"--policy.{key}={_flag_value(value)}")
    if cell.aug and cell.fusion in ("rgb", "early", "late"):
        # the policy's greenscreen_augment step: chroma-keys the green background of training frames.
        # Normal-only and blind policies see no RGB (the policy refuses greenscreen_p there): their "aug" row
        # differs from the plain one only by training on the green-screen rendering.
        argv += [f"--policy.greenscreen_p={s.greenscreen_p}", "--policy.greenscreen_backgrounds=procedural"]
    return argv


#: the keys an ACT row reads: fusion -> (wrist RGB, [normal image,] state)
ACT_INPUTS = {
    "act": ("observation.images.wrist", "observation.state"),
    "act_normal": ("observation.images.wrist", "observation.images.wrist_normal", "observation.state"),
}


def act_input_features(cell: Cell, dataset_root: str | Path) -> dict[str, dict]:
    """``--policy.input_features`` of an ACT row: its :data:`ACT_INPUTS`, typed and shaped as LeRobot reads
    them from the dataset (``annotate.image_policy_input_features``: no depth, no ``observation.normal``)."""
    from lerobot_normals.datasets.annotate import image_policy_input_features

    info = json.loads((Path(dataset_root) / "meta" / "info.json").read_text())
    available = image_policy_input_features(info["features"])
    missing = [k for k in ACT_INPUTS[cell.fusion] if k not in available]
    if missing:
        raise ValueError(
            f"train {cell.id}: the dataset at {dataset_root} has no {missing} (it has {sorted(available)}); "
            "act_normal trains on the annotated copy (data.ensure_normal_images)"
        )
    return {k: available[k] for k in ACT_INPUTS[cell.fusion]}


def act_train_argv(
    cell: Cell,
    dataset_root: str | Path,
    out_dir: str | Path,
    s: TrainSettings,
    num_workers: int = 0,
    device: str = "cpu",
) -> list[str]:
    """The ``lerobot-train --policy.type=act`` flags of an ACT row (module docstring)."""
    if cell.fusion not in ACT_FUSIONS:
        raise ValueError(f"act_train_argv: {cell.id} is not an ACT row ({list(ACT_FUSIONS)})")
    if cell.aug:
        raise ValueError(f"act_train_argv: {cell.id}: ACT rows have no augmented cell (see grid)")
    return [
        "--policy.type=act",
        f"--policy.device={device}",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        f"--policy.input_features={json.dumps(act_input_features(cell, dataset_root))}",
        f"--policy.chunk_size={s.chunk_size}",
        f"--policy.n_action_steps={s.chunk_size if s.n_action_steps is None else s.n_action_steps}",
        f"--policy.optimizer_lr={s.lr}",
        f"--policy.optimizer_lr_backbone={s.lr}",
        *_common_flags(cell, dataset_root, out_dir, s, num_workers),
    ]


def _common_flags(
    cell: Cell, dataset_root: str | Path, out_dir: str | Path, s: TrainSettings, num_workers: int
) -> list[str]:
    """The data, schedule and output flags every cell's ``lerobot-train`` shares."""
    return [
        "--dataset.repo_id=local/study",
        f"--dataset.root={Path(dataset_root).resolve()}",
        "--dataset.use_imagenet_stats=false",
        "--dataset.video_backend=pyav",
        f"--steps={s.steps}",
        f"--batch_size={s.batch_size}",
        f"--num_workers={int(num_workers)}",
        f"--save_freq={max(1, min(s.steps, 5000))}",
        f"--log_freq={s.log_freq}",
        f"--seed={1000 + cell.seed}",
        f"--output_dir={Path(out_dir).resolve()}",
        "--wandb.enable=false",
    ]


def add_live_normal_images(policy_dir: str | Path, dataset_root: str | Path, s: TrainSettings) -> Path:
    """Put the ``normal_estimation`` step that makes ``observation.images.wrist_normal`` live into an
    ``act_normal`` checkpoint's ``policy_preprocessor.json``, before its normalizer: the study's estimator,
    the camera annotate used for the training images (recorded in that feature's ``info.camera``), depth
    in metres (the env's), ``image_keys`` on and ``overwrite`` on (whatever the env gives, the policy
    sees the estimator's normals, as in training). Idempotent; returns the file."""
    from lerobot_normals.normals.cameras import Camera
    from lerobot_normals.processor import NormalEstimationProcessorStep, insert_preprocessor_step
    from lerobot_normals.study.data import NORMAL_IMAGE_CAMERA
    from lerobot_normals.transforms import normal_image_key

    key = normal_image_key(NORMAL_IMAGE_CAMERA)
    features = json.loads((Path(dataset_root) / "meta" / "info.json").read_text())["features"]
    recorded = (features.get(key, {}).get("info") or {}).get("camera")
    if recorded is None:
        raise ValueError(
            f"add_live_normal_images: {dataset_root} has no camera recorded with {key!r}; give the dataset "
            "annotate wrote (data.ensure_normal_images)"
        )
    camera = Camera.from_info(recorded, f"{key} info.camera")
    step = NormalEstimationProcessorStep(
        estimator=s.estimator,
        estimator_options=dict(s.estimator_options or {}),
        intrinsics=[list(row) for row in camera.intrinsics],
        camera_model=camera.model,
        distortion=list(camera.distortion) or None,
        cameras=[NORMAL_IMAGE_CAMERA],
        overwrite=True,
        depth_unit="m",
        image_keys=True,
    )
    return insert_preprocessor_step(policy_dir, step)


def _resume_config(cell: Cell, work_dir: str | Path) -> Path:
    """The train config of the cell's last LeRobot checkpoint (a killed training resumes from it)."""
    last = cell.train_dir(work_dir) / "run" / "checkpoints" / "last"
    return last / "pretrained_model" / "train_config.json"


def will_pretrain(cell: Cell, work_dir: str | Path, s: TrainSettings) -> bool:
    """Whether :func:`ensure_trained` needs the cell's pretrained encoders: with ``s.pretrain``, when the
    cell is neither trained nor resuming from a checkpoint (a resumed run keeps the encoders it has).
    Never for the ACT rows: they train their own random-init backbone."""
    if not s.pretrain or cell.fusion in ACT_FUSIONS or is_done(cell.train_dir(work_dir)):
        return False
    return not _resume_config(cell, work_dir).is_file()


def ensure_trained(
    cell: Cell,
    work_dir: str | Path,
    dataset_root: str | Path,
    s: TrainSettings,
    num_workers: int = 0,
    device: str = "cpu",
) -> Path:
    """Return the cell's final ``pretrained_model`` directory, training it on ``device`` unless its
    marker exists. A killed training resumes on ``device`` too, whichever device it started on."""
    cell_dir = cell.train_dir(work_dir)
    if is_done(cell_dir):
        marker = read_marker(cell_dir)
        if not s.matches(marker.get("settings", asdict(s))):
            raise ValueError(
                f"train {cell.id}: finished with other settings ({marker['settings']}) than now ({asdict(s)}); "
                f"use a new --name (or --work_dir) for a study with other settings, or delete {Path(work_dir)} "
                "to redo the study"
            )
        logger.info("train %s: done, reused", cell.id)
        return Path(marker["policy_dir"])
    run_dir = cell_dir / "run"
    last_cfg = _resume_config(cell, work_dir)
    if last_cfg.is_file():
        argv = [
            f"--config_path={last_cfg}",
            "--resume=true",
            f"--steps={s.steps}",
            f"--policy.device={device}",
        ]
        logger.info("train %s: resuming from %s", cell.id, last_cfg.parent)
    else:
        if run_dir.exists():
            shutil.rmtree(run_dir)
        if cell.fusion in ACT_FUSIONS:
            argv = act_train_argv(cell, dataset_root, run_dir, s, num_workers, device)
        else:
            encoders = ensure_pretrained(cell, work_dir, dataset_root, s, device) if s.pretrain else None
            argv = train_argv(cell, dataset_root, run_dir, s, num_workers, encoders, device)
    # visuo_normal estimates its normals live in training; ACT reads the annotated image
    recompute = cell.fusion in NORMAL_FUSIONS and cell.fusion not in ACT_FUSIONS
    spec = {"argv": argv, "recompute_normals": recompute}
    cell_dir.mkdir(parents=True, exist_ok=True)
    spec_path = cell_dir / "train_spec.json"
    spec_path.write_text(json.dumps(spec, indent=2))
    commit = source_commit()  # the code the cell trains with, before it runs (the tree may change later)
    wall = run_logged(
        python_module_cmd("lerobot_normals.study.worker", "train", str(spec_path)),
        cell_dir / "train.log",
        what=f"train {cell.id}",
    )
    policy_dir = (run_dir / "checkpoints" / "last" / "pretrained_model").resolve()
    if not (policy_dir / "model.safetensors").is_file():
        raise RuntimeError(f"train {cell.id}: no checkpoint at {policy_dir}; see {cell_dir / 'train.log'}")
    if cell.fusion == "act_normal":
        add_live_normal_images(policy_dir, dataset_root, s)
    write_marker(
        cell_dir,
        {
            "policy_dir": str(policy_dir),
            "steps": s.steps,
            "wall_s": wall,
            "cell": cell.id,
            "settings": asdict(s),
            "git_commit": commit,
            "device": device,
        },
    )
    logger.info("train %s: %d steps in %.0f s", cell.id, s.steps, wall)
    return policy_dir
