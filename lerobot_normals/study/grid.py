"""The study grid: fusion x augmentation x task x seed, and the evaluation conditions.

A :class:`Cell` is one trained policy. Cells share datasets: every cell of a task trains on the same
demos of that task, generated with the training scene's appearance, or the ``greenscreen`` appearance
for the augmented rows (whose green background is then keyed out and replaced during training).

The training scene is a study setting (:data:`SCENES`): ``randomized`` draws the ``train``
appearance anew each episode (domain randomisation), ``fixed`` shows one draw of it in every episode,
as a real lab scene does. Demos and the ``train`` and ``geometry_shift`` conditions use it alike.

Most rows are the project's ``visuo_normal`` policy, one per ``--policy.fusion``. Two are LeRobot's
own ACT (:data:`ACT_FUSIONS`), trained end to end from a random-init ResNet-18: ``act`` on the wrist
RGB and the state, ``act_normal`` on the wrist RGB, the wrist normals as one more camera
(``observation.images.wrist_normal``) and the state; the most direct test, for LeRobot users, of
whether normals make a policy's vision robust to a new background. ACT has no augmented row: the
augmented rows replace the green background inside visuo_normal's own training step
(``--policy.greenscreen_p``, a fresh draw each time a frame is read), which ACT lacks, and an offline
replacement (``lerobot-normals augment``) would be one fixed draw per frame, another recipe; training
ACT on the green-screen rendering without any replacement would be no augmentation at all.

The study runs on one of two sims (:data:`STUDY_ENVS`): the xArm insertion suite above, or Franka Kitchen
(``franka_kitchen``, the paper's Table 3, issue 19). A kitchen cell is one of :data:`KITCHEN_ROWS`: a
fusion and the self-supervised method that pretrains each of its encoders (DynaMo RGB, BYOL or DynaMo
normals, ...), all on the one kitchen dataset (task :data:`KITCHEN_TASK`), no augmentation, evaluated
on the standard scene only (condition ``train``: the kitchen has no held-out appearance).

The fixture placement is another (:data:`PLACEMENTS`): ``nominal`` puts the fixture at the task's
nominal pose in every demo and condition but ``geometry_shift``, so the robot state alone can tell
where it is; ``varied`` draws its pose from the geometry-shift range in every demo and condition, so
the wrist image must.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "FUSIONS",
    "IMAGE_FUSIONS",
    "ACT_FUSIONS",
    "NORMAL_FUSIONS",
    "TASKS",
    "SCENES",
    "PLACEMENTS",
    "Placement",
    "CONDITIONS",
    "Cell",
    "check_scene",
    "check_placement",
    "expand_grid",
    "data_appearance",
    "condition_env_kwargs",
    "dataset_dir",
    "normal_images_dir",
    "STUDY_ENVS",
    "KITCHEN_TASK",
    "KITCHEN_CONDITION",
    "KitchenRow",
    "KITCHEN_ROWS",
    "expand_kitchen_grid",
    "kitchen_dataset_dir",
]

#: the sims a study runs on: the xArm insertion suite (the paper's tables 1 and 2) or Franka Kitchen (table 3)
STUDY_ENVS: tuple[str, ...] = ("xarm_insertion", "franka_kitchen")

#: ``none`` is the blind baseline: the robot state alone, no image (``--policy.fusion=none``); ``act`` and
#: ``act_normal`` are LeRobot's ACT on the wrist RGB, and on the wrist RGB + normal image (module docstring)
FUSIONS: tuple[str, ...] = ("rgb", "early", "late", "normal", "none", "act", "act_normal")
#: the visuo_normal fusions that see the image
IMAGE_FUSIONS: tuple[str, ...] = ("rgb", "early", "late", "normal")
#: the rows trained as LeRobot's ACT (``--policy.type=act``), not as ``visuo_normal``
ACT_FUSIONS: tuple[str, ...] = ("act", "act_normal")
#: the rows whose policy reads normals (estimated from the wrist depth or RGB with the study's estimator)
NORMAL_FUSIONS: tuple[str, ...] = ("normal", "early", "late", "act_normal")
TASKS: tuple[str, ...] = ("plug_in_socket", "usb_insertion", "card_swipe")
#: evaluation condition -> env options: the training scene, unseen backgrounds/textures, shifted geometry,
#: and every background surface one flat key green (an uninformative background; the augmented rows
#: keep it in part of their training frames, so for them it is not new). Appended conditions keep the
#: episode seeds of the earlier ones (see ``evaluate.eval_seed``).
CONDITIONS: dict[str, dict[str, object]] = {
    "train": {"appearance": "train", "geometry_shift": False},
    "heldout": {"appearance": "heldout", "geometry_shift": False},
    "geometry_shift": {"appearance": "train", "geometry_shift": True},
    "greenscreen": {"appearance": "greenscreen", "geometry_shift": False},
}


#: training scene -> the appearance that stands for ``train`` (demos and the training-scene conditions)
SCENES: dict[str, str] = {"randomized": "train", "fixed": "fixed"}


def _check_choice(kind: str, value: str, valid: dict) -> str:
    if value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; valid {kind}s are {list(valid)}")
    return value


def check_scene(scene: str) -> str:
    return _check_choice("scene", scene, SCENES)


@dataclass(frozen=True)
class Placement:
    """Where the fixture stands: in the demos and the training-range conditions, and under the geometry shift.

    Ranges are fractions of the task's geometry-shift range (xy offset, yaw, tilt), as the sim's
    ``shift_range``: each component's magnitude is drawn in [lo, hi] x its range, either sign.
    """

    #: the demos' and the non-shift conditions' range; None: the task's nominal pose
    train: tuple[float, float] | None
    #: the ``geometry_shift`` condition's range
    shift: tuple[float, float] = (0.0, 1.0)
    #: the start box's frame (the sim's ``start_frame``): ``fixture`` follows a shifted fixture, so the
    #: start state tells where it is; ``nominal`` says nothing of the shift
    start: str = "fixture"
    #: half range of the fixture's x/y offset, mm (None: the task's own, 15)
    xy_mm: float | None = None


#: fixture placement -> :class:`Placement`. ``nominal``: the state alone can tell where the fixture is;
#: ``varied``: drawn from the whole shift range everywhere, the start box following it (the geometry
#: shift is then no shift beyond training); ``varied_beyond``: the same range, the start box fixed in the
#: nominal fixture's frame (the start state tells nothing of the shift: measured, a blind policy
#: reached 26% with the start following the fixture at 3 mm clearance), and a geometry shift strictly
#: beyond the range (every component at 1-1.5x its edge); ``wide``: ``varied_beyond`` with the fixture's
#: offset range doubled to +-30 mm (so the beyond-range shift reaches 30-45 mm)
PLACEMENTS: dict[str, Placement] = {
    "nominal": Placement(train=None),
    "varied": Placement(train=(0.0, 1.0)),
    "varied_beyond": Placement(train=(0.0, 1.0), shift=(1.0, 1.5), start="nominal"),
    "wide": Placement(train=(0.0, 1.0), shift=(1.0, 1.5), start="nominal", xy_mm=30.0),
}


def check_placement(placement: str) -> str:
    return _check_choice("placement", placement, PLACEMENTS)


def data_appearance(aug: bool, scene: str = "randomized") -> str:
    """Appearance the training demos are rendered with: green screen for the augmented rows."""
    return "greenscreen" if aug else SCENES[check_scene(scene)]


def condition_env_kwargs(
    condition: str, scene: str = "randomized", placement: str = "nominal"
) -> dict[str, object]:
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; valid conditions are {list(CONDITIONS)}")
    env = dict(CONDITIONS[condition])
    if env["appearance"] == "train":
        env["appearance"] = SCENES[check_scene(scene)]
    where = PLACEMENTS[check_placement(placement)]
    shift = where.shift if env["geometry_shift"] else where.train
    if shift is not None:
        env["geometry_shift"] = True
        if shift != (0.0, 1.0):  # the env's default range is left implicit (kwargs of earlier studies)
            env["shift_range"] = list(shift)
    if where.start != "fixture":
        env["start_frame"] = where.start
    if where.xy_mm is not None:
        env["shift_xy_mm"] = where.xy_mm
    return env


@dataclass(frozen=True, order=True)
class Cell:
    """One trained policy of the grid."""

    task: str
    fusion: str
    aug: bool
    seed: int
    #: the training scene (:data:`SCENES`); not part of :attr:`id`: a work directory holds one scene
    scene: str = "randomized"
    #: the fixture placement (:data:`PLACEMENTS`); not part of :attr:`id` either
    placement: str = "nominal"
    #: a kitchen cell's row (:data:`KITCHEN_ROWS`: its fusion and per-encoder pretraining); None for xArm cells
    row: str | None = None

    @property
    def id(self) -> str:
        if self.row is not None:
            return f"{self.task}/{self.row}/seed{self.seed}"
        return f"{self.task}/{self.fusion}-{'aug' if self.aug else 'noaug'}/seed{self.seed}"

    @property
    def methods(self) -> dict[str, str]:
        """{pretraining modality: method} the cell's row fixes (empty: the study's ``--train.pretrain``)."""
        return dict(KITCHEN_ROWS[self.row].methods) if self.row is not None else {}

    @property
    def appearance(self) -> str:
        return data_appearance(self.aug, self.scene)

    def train_dir(self, work_dir: str | Path) -> Path:
        return Path(work_dir) / "train" / self.id

    def eval_dir(self, work_dir: str | Path, condition: str) -> Path:
        return Path(work_dir) / "eval" / self.id / condition


def expand_grid(
    tasks: list[str] | tuple[str, ...],
    fusions: list[str] | tuple[str, ...],
    augs: list[bool] | tuple[bool, ...],
    seeds: list[int] | tuple[int, ...],
    scene: str = "randomized",
    placement: str = "nominal",
) -> list[Cell]:
    """All cells, validated and de-duplicated, in a stable order (task, aug, fusion, seed).

    The blind fusion ``none`` gets no augmented cell when the grid also has plain ones (it sees no image);
    the ACT rows never get one (the module docstring says why), so a grid of augmented rows only cannot
    have them.
    """
    check_scene(scene)
    check_placement(placement)
    for name, values, valid in (("task", tasks, TASKS), ("fusion", fusions, FUSIONS)):
        bad = [v for v in values if v not in valid]
        if bad:
            raise ValueError(f"unknown {name}(s) {bad}; valid: {list(valid)}")
    if not (tasks and fusions and augs and seeds):
        raise ValueError("the grid is empty: tasks, fusions, augs and seeds all need at least one value")
    act = [f for f in dict.fromkeys(fusions) if f in ACT_FUSIONS]
    if act and False not in augs:
        raise ValueError(
            f"fusions {act} have no augmented row (ACT has no green-screen replacement step), and augs="
            f"{list(augs)} asks for augmented rows only; add false to --grid.augs (e.g. --grid.augs='[false,true]')"
        )
    seen: dict[Cell, None] = {}
    for task, aug, fusion, seed in itertools.product(
        dict.fromkeys(tasks),
        dict.fromkeys(bool(a) for a in augs),
        dict.fromkeys(fusions),
        dict.fromkeys(seeds),
    ):
        if fusion == "none" and aug and False in augs:
            # the blind policy never sees an image: its augmented row would differ from the plain one only
            # by the rendering of images it ignores, so a grid with both keeps the plain one
            continue
        if fusion in ACT_FUSIONS and aug:
            continue
        seen[Cell(task=task, fusion=fusion, aug=aug, seed=int(seed), scene=scene, placement=placement)] = None
    return list(seen)


def dataset_dir(
    work_dir: str | Path,
    task: str,
    appearance: str,
    episodes: int,
    image_size: int,
    placement: str = "nominal",
    clearance_mm: float | None = None,
) -> Path:
    """Datasets are keyed by everything that changes their content, so a changed preset never reuses one.

    Placements with the same demos share a key (``varied`` keeps its name of earlier studies).
    """
    where = PLACEMENTS[check_placement(placement)]
    if where.train is None:
        varied = ""
    elif where.train == (0.0, 1.0) and where.start == "fixture":
        varied = "_varied"
    else:
        varied = f"_{placement}"
    gap = "" if clearance_mm is None else f"_c{float(clearance_mm):g}mm"
    return Path(work_dir) / "data" / f"{task}_{appearance}{varied}{gap}_ep{episodes}_px{image_size}"


def normal_images_dir(data_dir: str | Path, estimator: str) -> Path:
    """Beside a dataset's directory (:func:`dataset_dir`): its copy with the wrist normals as a camera image
    (``observation.images.wrist_normal``, by ``estimator``), which the ``act_normal`` cells train on."""
    data_dir = Path(data_dir)
    return data_dir.with_name(f"{data_dir.name}_normal_images_{estimator}")


#: the kitchen cells' task: one dataset of scripted 4-task demos, all 7 tasks allowed at evaluation
KITCHEN_TASK = "kitchen"
#: the kitchen's only evaluation condition: its standard scene (the env as DynaMo scored it)
KITCHEN_CONDITION = "train"


@dataclass(frozen=True)
class KitchenRow:
    """One row of the paper's Table 3: a fusion, the method pretraining each of its encoders, the paper's score."""

    fusion: str
    #: (pretraining modality, SSL method) of each encoder of ``fusion`` (study.pretrain.FUSION_ENCODERS)
    methods: tuple[tuple[str, str], ...]
    title: str
    #: the paper's mean tasks completed out of 4 (100 rollouts, human demos, DSINE normals); None: no number
    paper: float | None


#: The rows of issue 19, in the paper's order of Table 3.
KITCHEN_ROWS: dict[str, KitchenRow] = {
    "rgb_dynamo": KitchenRow("rgb", (("rgb", "dynamo"),), "RGB, DynaMo", 3.28),
    "normal_byol": KitchenRow("normal", (("normal", "byol"),), "Normals, BYOL", None),
    "normal_dynamo": KitchenRow("normal", (("normal", "dynamo"),), "Normals, DynaMo", 1.32),
    "late_dynamo_byol": KitchenRow(
        "late", (("rgb", "dynamo"), ("normal", "byol")), "Late fusion, DynaMo RGB + BYOL normals", 3.39
    ),
    "late_dynamo_dynamo": KitchenRow(
        "late", (("rgb", "dynamo"), ("normal", "dynamo")), "Late fusion, DynaMo RGB + DynaMo normals", 3.06
    ),
    "early_dynamo": KitchenRow("early", (("early", "dynamo"),), "Early fusion, DynaMo", 3.22),
}


def expand_kitchen_grid(rows: list[str] | tuple[str, ...], seeds: list[int] | tuple[int, ...]) -> list[Cell]:
    """The kitchen cells: every row x seed, validated and de-duplicated, in the order given (row, then seed)."""
    bad = [r for r in rows if r not in KITCHEN_ROWS]
    if bad:
        raise ValueError(f"unknown kitchen row(s) {bad}; valid: {list(KITCHEN_ROWS)} (--grid.rows)")
    if not (rows and seeds):
        raise ValueError(
            "the kitchen grid is empty: --grid.rows and --grid.seeds need at least one value each"
        )
    return [
        Cell(task=KITCHEN_TASK, fusion=KITCHEN_ROWS[row].fusion, aug=False, seed=int(seed), row=row)
        for row in dict.fromkeys(rows)
        for seed in dict.fromkeys(seeds)
    ]


def kitchen_dataset_dir(
    work_dir: str | Path, episodes: int, image_size: int, robot_mesh_cell_mm: float | None = None
) -> Path:
    """The kitchen demos' directory, keyed by everything that changes their content (as :func:`dataset_dir`)."""
    mesh = "" if robot_mesh_cell_mm is None else f"_mesh{float(robot_mesh_cell_mm):g}mm"
    return Path(work_dir) / "data" / f"{KITCHEN_TASK}_expert_ep{episodes}_px{image_size}{mesh}"
