"""Franka Kitchen demonstrations as a LeRobotDataset v3: physics first (the scripted expert, or the
original human demos), images afterwards. ``lerobot-normals generate --env=franka_kitchen`` runs this.

Contract:

- **Phase 1, physics** (:func:`record_states`): each attempt draws a 4-task order, uniformly among the
  ordered 4-subsets of the 7 tasks the scripted expert chains (:data:`EXPERT_TASKS`: all 7, the hinge
  cabinet since the expert's sixth pass, expert.py; 840 orders) from its own seed,
  resets the kitchen (:func:`make_kitchen`, the physics ``--env.type=franka_kitchen`` steps) with that
  seed, and runs :class:`KitchenExpert` on the order.
  DART-style noise, as the xArm generator does: the *executed* action is the expert's plus Gaussian
  noise (``noise_std``, on the 7 arm joints only: a perturbed gripper command drops the handle), clipped
  to [-1, 1]; the *label* is the clean expert action. An attempt is kept only if it completes all 4
  tasks of its order within ``max_steps`` (DynaMo's 280); it ends at the step that completes the
  fourth. Others are discarded, at most ``max_failures`` of them. Per frame it stores qpos (30), the
  full ``mj_getState(mjSTATE_INTEGRATION)`` (qpos, qvel, act, warm start, ctrl, time...: what restores
  the simulation exactly), the state the env observed (qpos[0:9] with the env's observation noise, as
  ``observation.state`` is at eval; float64, as gymnasium-robotics builds the next position target
  from this observed qpos, ``_last_robot_qpos``, so restoring a step needs it too), and the clean and
  executed actions.
- **States file** (:func:`save_states` / :func:`load_states`, one ``.npz``): the generator keeps it
  beside the dataset (``<root>.states.npz``), so a dataset at another image size is rendered from it
  without rerunning physics (``--kitchen.states_from=<file>``).
- **Phase 2, images** (:func:`write_dataset`): for each frame the kitchen is drawn at its qpos by
  :class:`KitchenCamera`, the env's own renderer (a frame is a function of qpos alone, so a recorded
  state gives the bit-identical frame the live env gave, tests/envs/test_kitchen_demos.py): RGB,
  z-depth in metres (0 on background) as LeRobot's native depth feature, and stored-form normals from
  that depth with the exact pinhole intrinsics. Features are what ``--env.type=franka_kitchen`` gives a
  policy at eval: ``observation.images.front`` (H,W,3), ``observation.images.front_depth`` (H,W,1),
  ``observation.normal`` (H,W,3), ``observation.state`` (9,), ``action`` (9,), 12 fps, the env's task
  string; each image feature's ``info.camera`` holds the pinhole camera.
- **The original demos** (:func:`load_dynamo_source`): Relay Policy Learning's demos as DynaMo
  repackaged them (``observations_seq.npy`` T x N x 60, the first 30 being qpos, robot then objects;
  ``actions_seq.npy`` T x N x 9; ``existence_mask.npy`` T x N, 1 on an episode's valid steps). Their
  qpos is set per step and rendered by the same phase 2; ``observation.state`` is the recorded
  qpos[0:9] and ``action`` the recorded action. Their qpos is what the recording observed, with its
  observation noise; no physics state beyond qpos is there to restore.

Why physics first: rendering dominates the cost. Measured on the 2-core VM under load (research note,
/work/shared/research/kitchen.md): ``env.step`` alone 127 steps/s, 128 px RGB 17 frames/s, step + RGB +
depth 9.2 steps/s, so ~130k frames take ~17 min of physics but ~4 h to render at 128 px. Failed
attempts cost physics only, and a second image size costs rendering only. Measured here, same VM at
load 4-7 (2026-12-17): ``generate --env=franka_kitchen --episodes=2 --image_size=128 --video=false``
ran 4 attempts (2 discarded at 3/4) in 31 s of physics, then rendered and wrote the 543 frames in
3.6 min (a 46 MB dataset; the states file 0.5 MB, ~1 KB a frame compressed).

Chain rate (``benchmarks/bench_kitchen_expert.py --sampled 40 --noise_std 0.1``, the same VM,
2026-12-17 15:14 UTC): 35 of 40 sampled orders (seeds 0-39) complete all 4 within 280 steps, so ~12%
of attempts are discarded; four failures ran out of steps at 3/4 with the microwave in the chain (its
transits are the slowest), one stopped at 1/4 (seed 34, the slide cabinet after the kettle).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_normals.envs.franka_kitchen import (
    ACTION_NAMES,
    CAMERA_NAME,
    DEFAULT_EPISODE_STEPS,
    STATE_NAMES,
    SUCCESS_TASKS,
    TASK_DESCRIPTION,
)
from lerobot_normals.envs.franka_kitchen.expert import EXPERT_TASKS

__all__ = [
    "STATES_FORMAT",
    "FPS",
    "KitchenEpisode",
    "KitchenStates",
    "sample_order",
    "rollout",
    "record_states",
    "states_path",
    "save_states",
    "load_states",
    "load_dynamo_source",
    "DYNAMO_FILES",
    "dataset_features",
    "write_dataset",
]

STATES_FORMAT = "lerobot_normals.kitchen_states/1"
FPS = 12  # 40 substeps of 2 ms (12.5 Hz), as the env config declares it
#: DynaMo's sim_kitchen directory: the files the conversion reads, and what each must hold
DYNAMO_FILES: dict[str, str] = {
    "observations_seq.npy": "float array T x N x D, D >= 30: per step, qpos (robot 9 + objects 21) first",
    "actions_seq.npy": "float array T x N x 9: the joint-velocity actions in [-1, 1]",
    "existence_mask.npy": "array T x N: 1 on each episode's valid steps (its length is the column's sum)",
}


@dataclass
class KitchenEpisode:
    """One episode's per-frame arrays (frame t: the state before action t) and what it did."""

    qpos: np.ndarray  # (T, 30) float64: what is rendered
    # (T, 9) observation.state as the env observed it (float64 from the expert: the env's next position
    # target is built from this noisy qpos, not the true one, so it is part of what restores a step)
    state: np.ndarray
    action: np.ndarray  # (T, 9) float32: the label (the clean expert action, or the recorded one)
    physics: np.ndarray | None = None  # (T, S) float64 mj_getState(mjSTATE_INTEGRATION); None for a source
    executed: np.ndarray | None = None  # (T, 9) float32 the action the sim ran (noise included)
    order: list[str] = field(default_factory=list)  # the tasks the expert was asked to do
    completed: list[str] = field(default_factory=list)  # the tasks gymnasium-robotics counted, in order
    seed: int | None = None

    def __len__(self) -> int:
        return len(self.qpos)


@dataclass
class KitchenStates:
    episodes: list[KitchenEpisode]
    meta: dict = field(default_factory=dict)  # how they were made (source, seed, noise, versions)
    failures: int = 0  # attempts discarded by phase 1


def sample_order(seed: int, tasks: Sequence[str] = EXPERT_TASKS, k: int = SUCCESS_TASKS) -> list[str]:
    """The 4-task order of attempt ``seed``: an ordered k-subset of ``tasks``, uniformly."""
    rng = np.random.default_rng([int(seed), 11])
    return [str(t) for t in rng.permutation(list(tasks))[:k]]


def rollout(
    kitchen,
    order: Sequence[str],
    seed: int,
    *,
    noise_std: float = 0.1,
    max_steps: int = DEFAULT_EPISODE_STEPS,
) -> tuple[KitchenEpisode, bool]:
    """Run the expert on ``order`` in ``kitchen`` (a :func:`make_kitchen`), from ``reset(seed=seed)``.

    Returns the episode (up to the step that completed the last task of ``order``, or ``max_steps``)
    and whether every task of ``order`` was completed.
    """
    import mujoco

    from lerobot_normals.envs.franka_kitchen.expert import KitchenExpert

    m, d = kitchen.model, kitchen.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    size = mujoco.mj_stateSize(m, spec)
    obs, _ = kitchen.reset(seed=int(seed))
    expert = KitchenExpert(m, d, kitchen.robot_env.dt, list(order))
    rng = np.random.default_rng([int(seed), 7])
    qpos, physics, state, label, executed = [], [], [], [], []
    success = False
    for _ in range(int(max_steps)):
        phys = np.empty(size)
        mujoco.mj_getState(m, d, phys, spec)
        qpos.append(d.qpos.copy())
        physics.append(phys)
        state.append(np.array(obs["observation"][: len(STATE_NAMES)], dtype=np.float64))
        clean = np.asarray(expert.action(), dtype=np.float32)
        run = clean.copy()
        if noise_std > 0:
            run[:7] = np.clip(clean[:7] + rng.normal(0.0, noise_std, 7), -1.0, 1.0)
        obs, _, terminated, _, _ = kitchen.step(run)
        label.append(clean)
        executed.append(run)
        if all(t in kitchen.episode_task_completions for t in order):
            success = True
            break
        if terminated or expert.done:
            break
    episode = KitchenEpisode(
        qpos=np.stack(qpos),
        state=np.stack(state),
        action=np.stack(label),
        physics=np.stack(physics),
        executed=np.stack(executed),
        order=list(order),
        completed=list(kitchen.episode_task_completions),
        seed=int(seed),
    )
    return episode, success


def record_states(
    episodes: int,
    *,
    seed: int = 0,
    noise_std: float = 0.1,
    max_steps: int = DEFAULT_EPISODE_STEPS,
    max_failures: int = 20,
    tasks: Sequence[str] = EXPERT_TASKS,
    robot_noise_ratio: float = 0.01,
    object_noise_ratio: float = 0.0005,
    progress: Callable[[str], None] | None = None,
) -> KitchenStates:
    """Phase 1: ``episodes`` expert episodes that each complete their 4 tasks (module docstring).

    Attempt i uses seed ``seed + i`` (its order and the env's noise). RuntimeError once more than
    ``max_failures`` attempts failed.
    """
    import mujoco

    from lerobot_normals.envs.franka_kitchen.gym_env import make_kitchen
    from lerobot_normals.progress import loop_line

    check_tasks(tasks)
    kitchen = make_kitchen(robot_noise_ratio, object_noise_ratio)
    kept: list[KitchenEpisode] = []
    failures, attempt, t0 = 0, int(seed), time.time()
    try:
        while len(kept) < episodes:
            order = sample_order(attempt, tasks)
            episode, ok = rollout(kitchen, order, attempt, noise_std=noise_std, max_steps=max_steps)
            attempt += 1
            if not ok:
                failures += 1
                if progress:
                    progress(
                        f"generate: physics attempt seed {attempt - 1} failed ({' -> '.join(order)}: "
                        f"{sum(t in episode.completed for t in order)}/4 done in {len(episode)} steps; "
                        f"{failures} failures so far)"
                    )
                if failures > max_failures:
                    raise RuntimeError(
                        f"the kitchen expert failed {failures} times (more than --max_failures="
                        f"{max_failures}) with {len(kept)} of {episodes} episodes kept; lower "
                        "--kitchen.noise_std or raise --max_failures"
                    )
                continue
            kept.append(episode)
            if progress:
                detail = f"{len(episode)} steps, {' -> '.join(order)}, seed {attempt - 1}"
                progress(
                    loop_line("generate: physics episode", len(kept), episodes, time.time() - t0, detail)
                )
    finally:
        kitchen.close()
    meta = {
        "source": "scripted_expert",
        "seed": int(seed),
        "noise_std": float(noise_std),
        "max_steps": int(max_steps),
        "tasks": list(tasks),
        "robot_noise_ratio": float(robot_noise_ratio),
        "object_noise_ratio": float(object_noise_ratio),
        "attempts": attempt - int(seed),
        "failures": failures,
        "mujoco": mujoco.__version__,
        "state_spec": "mjSTATE_INTEGRATION",
    }
    return KitchenStates(kept, meta, failures)


def check_tasks(tasks: Sequence[str]) -> list[str]:
    tasks = list(tasks)
    unknown = [t for t in tasks if t not in EXPERT_TASKS]
    if unknown or len(set(tasks)) != len(tasks) or len(tasks) < SUCCESS_TASKS:
        raise ValueError(
            f"--kitchen.tasks={tasks}: need at least {SUCCESS_TASKS} distinct tasks the expert can do, "
            f"from {list(EXPERT_TASKS)}" + (f" (unknown: {unknown})" if unknown else "")
        )
    return tasks


# ---------------------------------------------------------------------------------------- states file


def states_path(root: str | Path) -> Path:
    """Where a kitchen run keeps its phase-1 states: ``<root>.states.npz``, beside the dataset."""
    root = Path(root)
    return root.with_name(root.name + ".states.npz")


def save_states(path: str | Path, states: KitchenStates) -> Path:
    """Write ``states`` to one ``.npz`` atomically (:func:`lerobot_normals.fileio.atomic_write`)."""
    from lerobot_normals.fileio import atomic_write

    eps = states.episodes
    if not eps:
        raise ValueError("save_states: no episodes")
    arrays: dict[str, np.ndarray] = {
        "qpos": np.concatenate([e.qpos for e in eps]),
        "state": np.concatenate([e.state for e in eps]),
        "action": np.concatenate([e.action for e in eps]),
        "lengths": np.array([len(e) for e in eps], dtype=np.int64),
    }
    if all(e.physics is not None for e in eps):
        arrays["physics"] = np.concatenate([e.physics for e in eps])
    if all(e.executed is not None for e in eps):
        arrays["executed"] = np.concatenate([e.executed for e in eps])
    header = {
        "format": STATES_FORMAT,
        "meta": states.meta,
        "failures": states.failures,
        "episodes": [{"order": e.order, "completed": e.completed, "seed": e.seed} for e in eps],
    }
    arrays["header"] = np.array(json.dumps(header))

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    return atomic_write(Path(path), write)


def load_states(path: str | Path) -> KitchenStates:
    """Read a file :func:`save_states` wrote; ValueError naming the file when it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"--kitchen.states_from={path}: no such file (a <root>.states.npz of generate)"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(str(arrays.pop("header")))
    except Exception as err:  # noqa: BLE001  (any unreadable file is the same user error)
        raise ValueError(f"{path}: not a kitchen states file ({type(err).__name__}: {err})") from err
    if header.get("format") != STATES_FORMAT:
        raise ValueError(f"{path}: format {header.get('format')!r}, expected {STATES_FORMAT!r}")
    bounds = np.concatenate([[0], np.cumsum(arrays["lengths"])])
    infos = header["episodes"]
    episodes = []
    for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        episodes.append(
            KitchenEpisode(
                qpos=arrays["qpos"][a:b],
                state=arrays["state"][a:b],
                action=arrays["action"][a:b],
                physics=arrays["physics"][a:b] if "physics" in arrays else None,
                executed=arrays["executed"][a:b] if "executed" in arrays else None,
                order=list(infos[i]["order"]),
                completed=list(infos[i]["completed"]),
                seed=infos[i]["seed"],
            )
        )
    return KitchenStates(episodes, header.get("meta", {}), int(header.get("failures", 0)))


def load_dynamo_source(directory: str | Path) -> KitchenStates:
    """The original demos from a DynaMo ``sim_kitchen`` directory (:data:`DYNAMO_FILES`); the images
    (``obses/``) and goals (``onehot_goals.pth``) there are not read: phase 2 renders its own."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(
            f"--source={directory}: no such directory (expected DynaMo's sim_kitchen folder holding "
            f"{', '.join(DYNAMO_FILES)})"
        )
    arrays = {}
    for name, expected in DYNAMO_FILES.items():
        p = directory / name
        if not p.is_file():
            raise FileNotFoundError(f"--source={directory}: missing {name} (expected {expected})")
        try:
            arrays[name] = np.load(p, allow_pickle=False)
        except Exception as err:  # noqa: BLE001
            raise ValueError(
                f"--source: {p} is not a readable .npy file (expected {expected}): {err}"
            ) from err
    obs, act, mask = arrays["observations_seq.npy"], arrays["actions_seq.npy"], arrays["existence_mask.npy"]
    if obs.ndim != 3 or obs.shape[2] < 30:
        raise ValueError(
            f"--source: observations_seq.npy has shape {obs.shape}; expected {DYNAMO_FILES['observations_seq.npy']}"
        )
    if act.shape != obs.shape[:2] + (9,):
        raise ValueError(
            f"--source: actions_seq.npy has shape {act.shape}; expected {obs.shape[:2] + (9,)} "
            f"({DYNAMO_FILES['actions_seq.npy']}, the T x N of observations_seq.npy)"
        )
    if mask.shape != obs.shape[:2]:
        raise ValueError(
            f"--source: existence_mask.npy has shape {mask.shape}; expected {obs.shape[:2]} (T x N)"
        )
    episodes = []
    for i in range(obs.shape[1]):
        n = int(np.asarray(mask[:, i]).sum())
        if n == 0:
            continue
        episodes.append(
            KitchenEpisode(
                qpos=obs[:n, i, :30].astype(np.float64),
                state=obs[:n, i, : len(STATE_NAMES)].astype(np.float64),
                action=act[:n, i].astype(np.float32),
                seed=None,
                order=[],
                completed=[],
            )
        )
    if not episodes:
        raise ValueError(f"--source: {directory / 'existence_mask.npy'} marks no valid step in any episode")
    meta = {"source": "dynamo_sim_kitchen", "directory": str(directory.resolve()), "episodes": len(episodes)}
    return KitchenStates(episodes, meta, 0)


# ---------------------------------------------------------------------------------------- phase 2


def dataset_features(image_size: int, video: bool, camera=None) -> dict:
    """LeRobot features of a kitchen dataset: the keys and shapes ``--env.type=franka_kitchen`` gives a
    policy; ``camera`` (a ``Camera``) goes into each image feature's ``info``."""
    from lerobot_normals.envs.rendering import sim_dataset_features

    return sim_dataset_features(CAMERA_NAME, image_size, video, camera, STATE_NAMES, ACTION_NAMES)


#: episodes per part of the render (:mod:`lerobot_normals.datasets.parts`): a kill loses one part's
#: rendering at most, ~20 episodes x ~220 frames at ~9 frames/s (128 px, 2-core VM) = ~8 min
PART_EPISODES = 20


def states_digest(states: KitchenStates) -> str:
    """SHA-256 of what the render reads from ``states`` (per episode: qpos, state, action, in order):
    the fingerprint of a render in parts, so a resumed render is one of the same frames."""
    import hashlib

    h = hashlib.sha256()
    for e in states.episodes:
        for a in (e.qpos, e.state, e.action):
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
    return h.hexdigest()


def write_dataset(
    states: KitchenStates,
    root: str | Path,
    *,
    repo_id: str,
    image_size: int = 128,
    video: bool = True,
    render_profile: str = "fast",
    robot_mesh_cell_mm: float | None = None,
    progress: Callable[[str], None] | None = None,
    part_episodes: int | None = None,
) -> Path:
    """Phase 2: render every frame of ``states`` and write the LeRobotDataset at ``root`` (absent).

    The render goes in parts of ``part_episodes`` (default :data:`PART_EPISODES`) into ``<root>.partial``
    (:class:`lerobot_normals.datasets.parts.DatasetInParts`), joined into ``root`` at the end: a killed
    render run again with the same states and settings keeps its finished parts, and one with other
    settings is refused (the caller removes the work folder to start over). ``robot_mesh_cell_mm``:
    draw the robot from coarser meshes, as ``--env.robot_mesh_cell_mm`` does at eval (None: full)."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_normals.datasets.parts import DatasetInParts
    from lerobot_normals.envs.franka_kitchen.gym_env import KitchenCamera, make_kitchen
    from lerobot_normals.envs.franka_kitchen.meshes import coarsen_robot
    from lerobot_normals.progress import loop_line

    n_eps = len(states.episodes)
    fingerprint = {
        "job": "kitchen_render",
        "states_sha256": states_digest(states),
        "episodes": n_eps,
        "repo_id": repo_id,
        "image_size": int(image_size),
        "video": bool(video),
        "render_profile": render_profile,
        "robot_mesh_cell_mm": robot_mesh_cell_mm,
    }
    job = DatasetInParts(root, fingerprint, part_episodes=part_episodes or PART_EPISODES).open()
    n_parts = job.n_parts(n_eps)
    todo = [k for k in range(n_parts) if not job.done(k)]
    earlier = n_eps - sum(len(job.episodes(k, n_eps)) for k in todo)  # episodes of finished parts
    if progress and earlier:
        progress(
            f"generate: resuming {job.work}: {n_parts - len(todo)} of {n_parts} parts "
            f"({earlier} episodes) rendered by an earlier run"
        )
    kitchen = make_kitchen()
    coarsen_robot(kitchen.model, robot_mesh_cell_mm)  # before the renderer
    view = KitchenCamera(kitchen.model, image_size, depth=True, normals=True, render_profile=render_profile)
    features = dataset_features(view.image_size, video, view.camera_info())
    t0, rendered = time.time(), 0
    try:
        for k in todo:
            ds = LeRobotDataset.create(
                repo_id=repo_id,
                fps=FPS,
                features=features,
                root=job.begin(k),
                robot_type="franka_panda_kitchen_sim",
                use_videos=video,
            )
            try:
                for i in job.episodes(k, n_eps):
                    ep = states.episodes[i]
                    for t in range(len(ep)):
                        images = view.observation(ep.qpos[t])
                        ds.add_frame(
                            {
                                f"observation.images.{CAMERA_NAME}": images[CAMERA_NAME],
                                f"observation.images.{CAMERA_NAME}_depth": images[f"{CAMERA_NAME}_depth"],
                                "observation.normal": images["normal"],
                                "observation.state": np.asarray(ep.state[t], dtype=np.float32),
                                "action": np.asarray(ep.action[t], dtype=np.float32),
                                "task": TASK_DESCRIPTION,
                            }
                        )
                    ds.save_episode()
                    rendered += 1
                    if progress:
                        progress(
                            loop_line(
                                "generate: render episode",
                                earlier + rendered,
                                n_eps,
                                time.time() - t0,
                                f"{len(ep)} frames",
                                started_at=earlier,
                            )
                        )
            finally:
                ds.finalize()
            job.commit(k)
    finally:
        view.close()
        kitchen.close()
    if progress and n_parts > 1:
        progress(f"generate: joining {n_parts} parts of {job.work} (LeRobot's aggregate_datasets)")
    return job.publish(n_parts, repo_id)
