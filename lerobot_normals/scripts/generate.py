"""``lerobot-normals generate``: record scripted-expert demos as a LeRobotDataset v3, of the sim insertion
suite (``--env=xarm_insertion``, the default) or of Franka Kitchen (``--env=franka_kitchen``: the
scripted kitchen expert, or ``--source=<dir>`` to convert a local copy of the original human demos in
DynaMo's layout; the work is :mod:`lerobot_normals.envs.franka_kitchen.demos`, whose docstring states
its contract: physics first into ``<root>.states.npz``, images afterwards, any image size re-rendered
from that file with ``--kitchen.states_from``).

Why it looks like this:
- Demos are DART-style: the expert's action is perturbed (Gaussian noise plus rare bursts) before it is
  executed, while the *clean* expert action is recorded as the label, so the data shows recoveries
  from off-nominal states with correct actions (``--record_executed_action=true`` stores the executed
  one instead).
- The wrist camera (equidistant fisheye: model, 3x3 intrinsics, image size) is recorded in the
  ``info.camera`` of the wrist, depth and normal features, so ``annotate``, the dataset transform and
  the policy back-project through the right lens (see ``lerobot_normals.normals.cameras``).
- Depth is LeRobot 0.6's native depth feature, ``observation.images.wrist_depth`` (H,W,1) float32 metres,
  an ``image`` feature (lossless float TIFF) with ``info.is_depth_map`` and ``depth_unit`` = "m"; normals
  are ``depth_to_normals`` of the rendered depth, ``encode_normals``-ed and stored as PNG
  (``observation.normal``), never video.
- Progress: one line per saved episode on stdout (``episode i/N``, elapsed, time left from the mean
  episode time so far; :func:`lerobot_normals.progress.loop_line`), as recording takes minutes.
- Crash safety: the dataset is written to ``<root>.partial`` and renamed to ``root`` only after
  ``finalize()``; an existing ``root`` is never touched. A leftover ``.partial`` (a killed run) is an
  error unless ``--overwrite_partial=true``, except the kitchen's: its render (hours at the study's
  size) goes in parts of 20 episodes, so the same command with ``--kitchen.states_from=<root>.states.npz``
  takes up a killed render where it stopped (:mod:`lerobot_normals.datasets.parts`).
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np

from lerobot_normals.datasets.derived import partial_dir
from lerobot_normals.envs.xarm_insertion.options import SceneOptions

__all__ = ["GenerateConfig", "KitchenOptions", "ENVS", "generate", "main", "dataset_features"]

ENVS: tuple[str, ...] = ("xarm_insertion", "franka_kitchen")
DEFAULT_EPISODES = 50
#: the fields only ``--env=xarm_insertion`` reads (refused with ``--env=franka_kitchen`` when set)
XARM_ONLY = (
    "task",
    "appearance",
    "geometry_shift",
    "shift_range",
    "start_frame",
    "shift_xy_mm",
    "clearance_mm",
    "distractors",
    "noise_scale",
    "min_frames",
    "max_frames",
    "hold_frames",
)


def _expert_tasks() -> list[str]:
    from lerobot_normals.envs.franka_kitchen.expert import EXPERT_TASKS

    return list(EXPERT_TASKS)


@dataclass
class KitchenOptions:
    """``--kitchen.*``: the options of ``--env=franka_kitchen`` (lerobot_normals/envs/franka_kitchen/demos.py)."""

    # std of the Gaussian noise added to the 7 executed arm actions (in [-1, 1] units; the label stays clean)
    noise_std: float = 0.1
    # an attempt that has not completed its 4 tasks after this many steps is discarded (DynaMo's 280)
    max_steps: int = 280
    # the tasks the 4-task orders are drawn from (the scripted expert's 7, the hinge cabinet included)
    tasks: list[str] = field(default_factory=_expert_tasks)
    # render from this states file (the <root>.states.npz of an earlier run) instead of running physics
    states_from: str | None = None
    # draw the robot from meshes clustered in cells of this size, to match an eval with
    # --env.robot_mesh_cell_mm (None: the full meshes, the env's default)
    robot_mesh_cell_mm: float | None = None

    def validate(self) -> None:
        from lerobot_normals.envs.franka_kitchen.demos import check_tasks
        from lerobot_normals.envs.franka_kitchen.gym_env import check_robot_mesh_cell_mm

        try:
            check_robot_mesh_cell_mm(self.robot_mesh_cell_mm)
        except ValueError as err:
            raise ValueError(f"--kitchen.{err}") from None

        if not (np.isfinite(self.noise_std) and 0.0 <= self.noise_std <= 1.0):
            raise ValueError(f"--kitchen.noise_std must be in [0, 1] (action units), got {self.noise_std!r}")
        if not 4 <= int(self.max_steps) <= 10_000:
            raise ValueError(f"--kitchen.max_steps must be in [4, 10000] steps, got {self.max_steps}")
        check_tasks(self.tasks)


@dataclass
class GenerateConfig(SceneOptions):
    """generate's flags: the scene's (SceneOptions, for --env=xarm_insertion; image_size
    and render_profile serve the kitchen too), then the generator's own."""

    # which sim: xarm_insertion (the insertion suite) or franka_kitchen
    env: str = "xarm_insertion"
    task: str = "plug_in_socket"
    # episodes to write (default 50; with --source or --kitchen.states_from: all there, or the first N)
    episodes: int | None = None
    # output directory of the new dataset; must not exist
    root: str | None = None
    repo_id: str | None = None  # default: local/xarm_<task>_<appearance>
    seed: int = 0
    # action noise scale for DART-style demos (0 = clean expert)
    noise_scale: float = 1.0
    record_executed_action: bool = False
    # store the RGB stream as video (AV1 via LeRobot) instead of PNG images
    video: bool = True
    # episode length bounds in frames at 6 Hz (5-10 s)
    min_frames: int = 30
    max_frames: int = 60
    # frames recorded after success (the expert holds the seated pose)
    hold_frames: int = 6
    # episodes whose expert run fails are discarded; stop after this many failures (default: 20, or a
    # fifth of the episodes when that is more: the kitchen expert fails ~7% of its sampled 4-task chains,
    # so the study's 566 demos expect ~40 failures, past a fixed 20)
    max_failures: int | None = None
    # delete a leftover <root>.partial (a killed run) and start over; without it a leftover is refused,
    # except a kitchen render's of the same states and settings, which is taken up where it stopped
    overwrite_partial: bool = False
    # franka_kitchen only: convert the original demos from this local DynaMo sim_kitchen directory
    source: str | None = None
    kitchen: KitchenOptions = field(default_factory=KitchenOptions)

    def failures_allowed(self, episodes: int) -> int:
        """``--max_failures``, or its default for ``episodes`` episodes (see the field)."""
        return int(self.max_failures) if self.max_failures is not None else max(20, int(episodes) // 5)

    def __post_init__(self) -> None:
        if self.max_failures is not None and self.max_failures < 0:
            raise ValueError(f"--max_failures must be >= 0, got {self.max_failures}")
        if self.env not in ENVS:
            raise ValueError(f"--env={self.env}: unknown env; valid envs are {list(ENVS)}")
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.seed < 0:  # numpy's generators take no negative seed: refused here, not at the first episode
            raise ValueError(
                f"--seed must be >= 0 (the first episode's seed; later ones count up), got {self.seed}"
            )
        if self.env == "franka_kitchen":
            self._check_kitchen()
        else:
            self._check_xarm()

    def _check_kitchen(self) -> None:
        from lerobot_normals.envs.franka_kitchen.gym_env import check_image_size
        from lerobot_normals.envs.rendering import check_render_profile

        defaults = GenerateConfig.__dataclass_fields__
        for name in XARM_ONLY:
            f = defaults[name]
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            if getattr(self, name) != default:
                raise ValueError(f"--{name} applies to --env=xarm_insertion only, not --env=franka_kitchen")
        try:
            check_image_size(self.image_size)
        except ValueError as err:
            raise ValueError(f"--image_size: {err} (the kitchen's datasets use 128 or 224)") from None
        check_render_profile(self.render_profile)
        self.kitchen.validate()
        if self.source is not None and self.kitchen.states_from is not None:
            raise ValueError("--source and --kitchen.states_from are alternatives: give one")
        if self.record_executed_action and (self.source is not None):
            raise ValueError("--record_executed_action: the original demos (--source) record one action only")

    def _check_xarm(self) -> None:
        if self.source is not None:
            raise ValueError("--source applies to --env=franka_kitchen only (the original kitchen demos)")
        if self.kitchen != KitchenOptions():
            raise ValueError("--kitchen.* options apply to --env=franka_kitchen only")
        self.check(self.task)
        if not 1 <= self.min_frames <= self.max_frames:
            raise ValueError(f"need 1 <= min_frames <= max_frames, got {self.min_frames}, {self.max_frames}")
        if self.hold_frames < 0:
            raise ValueError(
                f"--hold_frames must be >= 0 (frames kept after success), got {self.hold_frames}"
            )
        if not (np.isfinite(self.noise_scale) and self.noise_scale >= 0.0):
            # a negative scale fell through every `scale > 0` test: a clean expert under a noisy-looking flag
            raise ValueError(f"--noise_scale must be >= 0 (0: the clean expert), got {self.noise_scale!r}")


def dataset_features(image_size: int, video: bool, camera=None) -> dict:
    """LeRobot features of a generated dataset; ``camera`` (a ``Camera``) goes into each image's ``info``."""
    from lerobot_normals.envs.rendering import sim_dataset_features
    from lerobot_normals.envs.xarm_insertion.sim import ACTION_NAMES, STATE_NAMES

    return sim_dataset_features("wrist", image_size, video, camera, STATE_NAMES, ACTION_NAMES)


def _encoded_normals(sim) -> np.ndarray:
    return sim.encoded_normals()


def _run_episode(sim, cfg: GenerateConfig, seed: int) -> list[dict] | None:
    """One expert episode; returns its frames, or None if the expert did not succeed."""
    from lerobot_normals.envs.xarm_insertion.experts import add_action_noise, noise_weight

    obs = sim.reset(seed=seed)
    obs["normal"] = _encoded_normals(sim)
    rng = np.random.default_rng([seed, 7])
    frames: list[dict] = []
    success_at: int | None = None
    burst = 0
    while len(frames) < cfg.max_frames:
        clean = sim.expert_action()
        weight = noise_weight(sim)
        scale = cfg.noise_scale * weight
        if burst > 0 and weight == 1.0:
            burst -= 1
            scale *= 4.0
        elif cfg.noise_scale > 0 and weight == 1.0 and rng.random() < 0.05:
            burst = 2
        executed = add_action_noise(clean, rng, scale) if scale > 0 and success_at is None else clean
        applied = sim.apply_action(executed)
        label = applied if cfg.record_executed_action else sim.clip_action(clean).astype(np.float32)
        frames.append(
            {
                "observation.images.wrist": obs["wrist"],
                "observation.images.wrist_depth": obs["wrist_depth"],
                "observation.normal": obs["normal"],
                "observation.state": obs["state"],
                "action": label,
            }
        )
        obs = sim.observation()
        obs["normal"] = _encoded_normals(sim)
        if success_at is None and sim.is_success():
            success_at = len(frames)
        if success_at is not None and len(frames) >= max(cfg.min_frames, success_at + cfg.hold_frames):
            return frames
    return None


def _output_dirs(cfg: GenerateConfig, *, resumable: bool = False) -> tuple[Path, Path]:
    """(root, partial), after refusing an existing root and clearing a leftover partial if asked.

    ``resumable``: a leftover partial is left for the writer to take up (the kitchen render in parts,
    which checks that it is its own and of the same settings) instead of being refused."""
    if cfg.root is None:
        raise ValueError("--root is required (the new dataset's directory; it must not exist)")
    root = Path(cfg.root).expanduser().resolve()
    partial = partial_dir(root)
    if root.exists():
        raise FileExistsError(f"{root} already exists; refusing to overwrite it (pick a new --root)")
    if partial.exists():
        if resumable and not cfg.overwrite_partial:
            return root, partial
        if not cfg.overwrite_partial:
            raise FileExistsError(
                f"{partial} is left over from an interrupted run (its dataset is incomplete); "
                "delete it or pass --overwrite_partial=true to start over"
            )
        shutil.rmtree(partial)
    partial.parent.mkdir(parents=True, exist_ok=True)
    return root, partial


def generate(cfg: GenerateConfig) -> Path:
    """Write the dataset and return its root."""
    if cfg.env == "franka_kitchen":
        return generate_kitchen(cfg)
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.envs.xarm_insertion.sim import XArmInsertionSim
    from lerobot_normals.fileio import replace_dir
    from lerobot_normals.progress import emit, loop_line

    root, partial = _output_dirs(cfg)
    episodes = DEFAULT_EPISODES if cfg.episodes is None else cfg.episodes
    repo_id = cfg.repo_id or f"local/xarm_{cfg.task}_{cfg.appearance}"
    sim = XArmInsertionSim(cfg.task, **cfg.sim_kwargs())
    ds = LeRobotDataset.create(
        repo_id=repo_id,
        fps=sim.control_hz,
        features=dataset_features(sim.image_size, cfg.video, sim.camera),
        root=partial,
        robot_type="xarm7_sim",
        use_videos=cfg.video,
    )
    t0 = time.time()
    failures, seed, saved = 0, cfg.seed, 0
    try:
        while saved < episodes:
            frames = _run_episode(sim, cfg, seed)
            seed += 1
            if frames is None:
                failures += 1
                logging.warning("expert failed on seed %d (%d failures so far)", seed - 1, failures)
                if failures > cfg.failures_allowed(episodes):
                    raise RuntimeError(
                        f"the expert failed {failures} times; aborting (dataset left at {partial})"
                    )
                continue
            for frame in frames:
                ds.add_frame({**frame, "task": sim.task_description})
            ds.save_episode()
            saved += 1
            detail = f"{len(frames)} frames, seed {seed - 1}"
            emit(loop_line("generate: episode", saved, episodes, time.time() - t0, detail))
    finally:
        ds.finalize()
        sim.close()
    replace_dir(partial, root)  # one durable rename: root appears complete or not at all
    print(
        f"wrote {saved} episodes ({failures} expert failures skipped) of {cfg.task}/{cfg.appearance} "
        f"to {root} in {time.time() - t0:.0f} s"
    )
    return root


def generate_kitchen(cfg: GenerateConfig) -> Path:
    """``--env=franka_kitchen``: states (phase 1, ``--source`` or ``--kitchen.states_from``), then images."""
    from lerobot_normals.envs.franka_kitchen import demos
    from lerobot_normals.progress import emit

    k = cfg.kitchen
    root, _ = _output_dirs(cfg, resumable=True)
    keep = demos.states_path(root)
    t0 = time.time()
    if k.states_from is None and keep.exists():
        raise FileExistsError(
            f"{keep} exists (the states of an earlier run); render from it with "
            f"--kitchen.states_from={keep}, or delete it"
        )
    if k.states_from is not None:
        states = demos.load_states(k.states_from)
        made = f"from {k.states_from}"
    elif cfg.source is not None:
        states = demos.load_dynamo_source(cfg.source)
        made = f"converted from {cfg.source}"
    else:
        episodes = DEFAULT_EPISODES if cfg.episodes is None else cfg.episodes
        states = demos.record_states(
            episodes,
            seed=cfg.seed,
            noise_std=k.noise_std,
            max_steps=k.max_steps,
            max_failures=cfg.failures_allowed(episodes),
            tasks=k.tasks,
            progress=emit,
        )
        made = f"by the scripted expert ({states.failures} failed attempts discarded)"
    if cfg.episodes is not None and (k.states_from is not None or cfg.source is not None):
        states.episodes = states.episodes[: cfg.episodes]
    if k.states_from is None:
        demos.save_states(keep, states)  # before any image: a crash in phase 2 keeps the physics
    if cfg.record_executed_action:
        if any(e.executed is None for e in states.episodes):
            raise ValueError("--record_executed_action: these states hold no executed actions")
        for e in states.episodes:
            e.action = e.executed
    demos.write_dataset(  # in parts into <root>.partial: a killed render resumes (datasets/parts.py)
        states,
        root,
        repo_id=cfg.repo_id
        or ("local/franka_kitchen_relay" if cfg.source else "local/franka_kitchen_expert"),
        image_size=cfg.image_size,
        video=cfg.video,
        render_profile=cfg.render_profile,
        robot_mesh_cell_mm=k.robot_mesh_cell_mm,
        progress=emit,
    )
    frames = sum(len(e) for e in states.episodes)
    print(
        f"wrote {len(states.episodes)} kitchen episodes ({frames} frames, {made}) to {root} in "
        f"{time.time() - t0:.0f} s; states kept in {k.states_from or keep}"
    )
    return root


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    cfg = draccus.parse(config_class=GenerateConfig, args=argv)
    generate(cfg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
