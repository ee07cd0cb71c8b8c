"""``XArmInsertionSim``: the low-level simulator behind the gym env and the ``xarm`` robot's sim backend.

One object per (task, appearance, image size, render profile). It owns the MuJoCo model, the wrist
camera (emulated fisheye) and the Cartesian controller, and speaks the real robot's interface:

- action (7,) = [dx, dy, dz (m), droll, dpitch, dyaw (rad), gripper (0 open .. 1 closed)]: a delta in
  the *tool* frame, T_goal = T_tcp * [R(droll, dpitch, dyaw) | (dx, dy, dz)] with R = Rz Ry Rx (xArm
  roll/pitch/yaw), clipped per axis to ``max_translation`` / ``max_rotation`` per 1/6 s step;
- state (7,) = TCP pose in the base frame [x, y, z, roll, pitch, yaw] + measured gripper closure;
- wrist RGB (H, W, 3) uint8, z-depth (H, W, 1) float32 metres (0 = nothing hit), intrinsics.

Geometry (start pose, fixture shift, distractor placement) and appearance draw from independent random
streams of the same seed, so one seed gives the same geometry under every appearance set.

Speed (issue 18): evaluation rollouts dominate the study's cost, so :meth:`XArmInsertionSim.apply_action`
keeps its Python small (the IK tick written for call cost, the interpolated target's end computed once,
four substeps per ``mj_step`` call) and the fisheye depth goes through a precomputed resampler; the render
is one pass, the normals run torch on one thread. All of it is bit-identical to the straightforward step
(tests/envs/test_fast_step.py). With normals off the ``make_env`` step runs at 0.43 of its render rate
at 64 px and 0.56-0.57 at 128 px (0.33 and 0.46-0.49 before, same run, load 4.4: benchmarks/RESULTS.md).
The rest is MuJoCo's own physics (80 substeps of the elliptic-cone contacts, about 15 % of the step)
and the IK's 20 ticks of small numpy products (16-20 %); with the physics unchanged the ratio could not
pass 0.61-0.70 at 64 px.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from lerobot_normals.constants import KEY_GREEN_RGB, XARM_ACTION_NAMES, XARM_STATE_NAMES
from lerobot_normals.envs.rendering import CameraRenderer, one_torch_thread
from lerobot_normals.envs.xarm_insertion import experts
from lerobot_normals.envs.xarm_insertion.appearance import AppearanceRandomizer, check_appearance
from lerobot_normals.envs.xarm_insertion.controller import DLSInverseKinematics
from lerobot_normals.envs.xarm_insertion.fisheye import EquidistantFisheye
from lerobot_normals.envs.xarm_insertion.kinematics import (
    HOME_QPOS,
    pose_matrix,
    quat_from_matrix,
    rot_x,
    rot_y,
    rot_z,
)
from lerobot_normals.envs.xarm_insertion.scene import CONTROL_HZ, N_DISTRACTORS, N_SUBSTEPS, build_scene_xml
from lerobot_normals.envs.xarm_insertion.tasks import TaskSpec, get_task, tip_in_fixture
from lerobot_normals.geometry.pose import (
    matrix_to_rotvec,
    rotvec_to_matrix_unchecked,
    rpy_to_matrix,
    state_rpy,
)

__all__ = [
    "XArmInsertionSim",
    "STATE_NAMES",
    "ACTION_NAMES",
    "check_shift_range",
    "check_start_frame",
    "MAX_SHIFT_SCALE",
    "START_FRAMES",
]

STATE_NAMES: tuple[str, ...] = XARM_STATE_NAMES
ACTION_NAMES: tuple[str, ...] = XARM_ACTION_NAMES
_IK_TICKS = 20  # IK updates per control period (120 Hz)
_FINGER_OPEN = 0.0425


#: how far beyond its task's geometry-shift range a fixture may be drawn (IK reach of the start pose)
MAX_SHIFT_SCALE = 2.0


#: where a task's start box is defined: ``fixture``, in the (possibly shifted) fixture's frame, so the
#: start pose follows the fixture and the robot state at the start tells where it is; ``nominal``, in
#: the frame of the fixture's nominal pose, so the start pose says nothing of a shift and only the
#: image can (the fixture stays in view: with the offset at +-30 mm the entrance is at most 19 degrees
#: off-axis from the start pose, 27 degrees at 30-45 mm, inside the 100-degree fisheye; measured with
#: benchmarks/bench_task_geometry.py)
START_FRAMES: tuple[str, ...] = ("fixture", "nominal")


def check_start_frame(start_frame: str) -> str:
    if start_frame not in START_FRAMES:
        raise ValueError(f"start_frame: expected one of {list(START_FRAMES)}, got {start_frame!r}")
    return start_frame


def check_shift_range(shift_range) -> tuple[float, float]:
    """``(lo, hi)``: the geometry shift draws each component's magnitude in [lo, hi] x the task's range.

    (0, 1) is the whole range (the default); (1, 1.5) is strictly beyond it, every component at once.
    """
    try:
        lo, hi = (float(v) for v in shift_range)
    except (TypeError, ValueError):
        raise ValueError(f"shift_range: expected two numbers (lo, hi), got {shift_range!r}") from None
    if not 0.0 <= lo <= hi <= MAX_SHIFT_SCALE or hi == 0.0:
        raise ValueError(
            f"shift_range: expected 0 <= lo <= hi <= {MAX_SHIFT_SCALE} with hi > 0 (fractions of the task's "
            f"geometry-shift range), got {shift_range!r}"
        )
    return lo, hi


class XArmInsertionSim:
    """Simulated xArm 7 + gripper + wrist fisheye holding an object above its fixture."""

    control_hz: int = CONTROL_HZ
    #: per-step action limits (|dx|, |dy|, |dz| in m; |droll|, |dpitch|, |dyaw| in rad)
    max_translation: float = 0.02
    max_rotation: float = 0.15

    def __init__(
        self,
        task: str,
        appearance: str = "train",
        image_size: int = 128,
        render_profile: str = "fast",
        geometry_shift: bool = False,
        distractors: bool = False,
        fisheye_fov_deg: float = 100.0,
        clearance: float | None = None,
        shift_range: tuple[float, float] = (0.0, 1.0),
        start_frame: str = "fixture",
        shift_xy: float | None = None,
    ) -> None:
        self.task: TaskSpec = get_task(task, clearance, shift_xy)
        self.shift_range = check_shift_range(shift_range)
        self.start_frame = check_start_frame(start_frame)
        self.appearance = check_appearance(appearance)
        self.fisheye = EquidistantFisheye(image_size, fov_deg=fisheye_fov_deg)
        self.image_size = self.fisheye.size
        self.geometry_shift = bool(geometry_shift)
        self.distractors = bool(distractors)
        self.model = mujoco.MjModel.from_xml_string(build_scene_xml(self.task))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "wrist")
        m.cam_fovy[self._cam_id] = self.fisheye.pinhole_fovy_deg
        n = self.fisheye.pinhole_size
        self.renderer = CameraRenderer(m, self._cam_id, n, n, profile=render_profile)
        self.render_profile = render_profile
        self.ik = DLSInverseKinematics(m)
        self._appearance = AppearanceRandomizer(m, self.appearance)
        self._bg_lookup = np.zeros(m.ngeom + 1, dtype=bool)  # index -1 (no geom) maps to the last entry
        self._bg_lookup[self._appearance.background_geoms] = True
        self._bg_lookup[-1] = True
        name = lambda t, s: mujoco.mj_name2id(m, t, s)  # noqa: E731
        self._tcp_site = name(mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self._obj_body = name(mujoco.mjtObj.mjOBJ_BODY, "object")
        self._fix_body = name(mujoco.mjtObj.mjOBJ_BODY, "fixture")
        self._fix_mocap = int(m.body_mocapid[self._fix_body])
        self._distractor_mocap = [
            int(m.body_mocapid[name(mujoco.mjtObj.mjOBJ_BODY, f"distractor{i}")])
            for i in range(N_DISTRACTORS)
        ]
        self._weld = name(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        self._obj_qadr = int(m.jnt_qposadr[name(mujoco.mjtObj.mjOBJ_JOINT, "object_free")])
        self._finger_qadr = [
            int(m.jnt_qposadr[name(mujoco.mjtObj.mjOBJ_JOINT, f"{s}_finger_joint")])
            for s in ("left", "right")
        ]
        self._arm_act = np.arange(7)
        self._finger_act = np.array([7, 8])
        # grasp: object tip at grasp_tip_offset along the tool z, object z pointing back at the gripper
        self.tool_T_obj = pose_matrix(rot_x(math.pi), np.array([0.0, 0.0, self.task.grasp_tip_offset]))
        self._q_cmd = np.array(HOME_QPOS)
        self._gripper_cmd = 1.0
        self._frame_cache: tuple | None = None
        self._steps = 0
        self._swipe_armed = False
        self._swipe_done = False
        self.rng = np.random.default_rng()
        self.reset(seed=0)

    # ------------------------------------------------------------------ properties
    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 intrinsics of the equidistant fisheye output (r = f theta; OpenCV fisheye with D = 0)."""
        return self.fisheye.intrinsics

    @property
    def camera_model(self) -> str:
        return "equidistant"

    @property
    def camera(self):
        """The wrist camera of the emitted images as a :class:`lerobot_normals.normals.cameras.Camera`."""
        from lerobot_normals.normals.cameras import Camera

        return Camera(self.camera_model, self.intrinsics, (), self.image_size, self.image_size)

    @property
    def fixture_pose(self) -> np.ndarray:
        return pose_matrix(self.data.xmat[self._fix_body].reshape(3, 3), self.data.xpos[self._fix_body])

    @property
    def object_pose(self) -> np.ndarray:
        return pose_matrix(self.data.xmat[self._obj_body].reshape(3, 3), self.data.xpos[self._obj_body])

    @property
    def tcp_pose(self) -> np.ndarray:
        return pose_matrix(
            self.data.site_xmat[self._tcp_site].reshape(3, 3), self.data.site_xpos[self._tcp_site]
        )

    @property
    def grasped(self) -> bool:
        return bool(self.data.eq_active[self._weld])

    @property
    def task_description(self) -> str:
        return self.task.description

    def tip_in_fixture(self) -> tuple[np.ndarray, np.ndarray]:
        """Object tip position and rotation in the fixture frame (what success and the expert use)."""
        return tip_in_fixture(self.fixture_pose, self.object_pose)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None) -> dict:
        """New episode: fixture (and optional shift/distractors), start pose, appearance; returns observation()."""
        ss = np.random.SeedSequence(seed)
        geo_rng, app_rng, self.rng = (np.random.default_rng(s) for s in ss.spawn(3))
        m, d, t = self.model, self.data, self.task
        mujoco.mj_resetData(m, d)
        # fixture pose
        fix_pos = np.array(t.fixture_pos, dtype=np.float64)
        fix_rot = np.eye(3)
        if self.geometry_shift:
            lo, hi = self.shift_range
            if (lo, hi) == (0.0, 1.0):  # the whole range: the draws of every study before shift_range
                fix_pos[:2] += geo_rng.uniform(-t.shift_xy, t.shift_xy, size=2)
                tilt = geo_rng.uniform(-t.shift_tilt, t.shift_tilt, size=2)
                yaw = geo_rng.uniform(-t.shift_yaw, t.shift_yaw)
            else:  # each component's magnitude in [lo, hi] x its range, either sign
                u = geo_rng.uniform(lo, hi, size=5) * geo_rng.choice((-1.0, 1.0), size=5)
                fix_pos[:2] += u[:2] * t.shift_xy
                tilt = u[2:4] * t.shift_tilt
                yaw = u[4] * t.shift_yaw
            fix_rot = rot_z(yaw) @ rot_y(tilt[1]) @ rot_x(tilt[0])
        d.mocap_pos[self._fix_mocap] = fix_pos
        d.mocap_quat[self._fix_mocap] = quat_from_matrix(fix_rot)
        world_T_fix = pose_matrix(fix_rot, fix_pos)
        # distractors: placed from the geometry stream so every appearance set sees the same scene
        for k, mid in enumerate(self._distractor_mocap):
            if self.distractors:
                ang = geo_rng.uniform(0, 2 * math.pi)
                rad = geo_rng.uniform(0.17, 0.32)
                pos = fix_pos[:2] + rad * np.array([math.cos(ang), math.sin(ang)])
                d.mocap_pos[mid] = (pos[0], pos[1], 0.03 if k % 4 != 3 else 0.012)
                d.mocap_quat[mid] = quat_from_matrix(rot_z(geo_rng.uniform(0, math.pi)))
            else:
                d.mocap_pos[mid] = (0.0, 0.0, -3.0)
        # start pose of the object tip in the fixture frame (or the nominal fixture's: see START_FRAMES)
        tip = geo_rng.uniform(t.start_low, t.start_high)
        yaw = geo_rng.uniform(-t.start_yaw, t.start_yaw)
        world_T_start = (
            world_T_fix
            if self.start_frame == "fixture"
            else pose_matrix(np.eye(3), np.array(t.fixture_pos, dtype=np.float64))
        )
        world_T_obj = world_T_start @ pose_matrix(rot_z(yaw), tip)
        world_T_tool = world_T_obj @ np.linalg.inv(self.tool_T_obj)
        q, err = self.ik.solve(np.array(HOME_QPOS), world_T_tool[:3, 3], world_T_tool[:3, :3], iters=400)
        if err > 1e-3:
            raise RuntimeError(
                f"start pose unreachable (IK error {err * 1000:.1f} mm); check the task's start box"
            )
        d.qpos[self.ik.qadr] = q
        d.ctrl[self._arm_act] = q
        hw = t.grasp_half_width
        for adr in self._finger_qadr:
            d.qpos[adr] = hw
        d.ctrl[self._finger_act] = hw
        d.qpos[self._obj_qadr : self._obj_qadr + 3] = world_T_obj[:3, 3]
        d.qpos[self._obj_qadr + 3 : self._obj_qadr + 7] = quat_from_matrix(world_T_obj[:3, :3])
        # weld: relative pose of the object in link7 (flange) = TCP offset composed with the grasp
        flange_T_tool = pose_matrix(np.eye(3), np.array([0.0, 0.0, 0.172]))
        flange_T_obj = flange_T_tool @ self.tool_T_obj
        eq = m.eq_data[self._weld]
        eq[0:3] = 0.0  # anchor
        eq[3:6] = flange_T_obj[:3, 3]
        eq[6:10] = quat_from_matrix(flange_T_obj[:3, :3])
        eq[10] = 1.0  # torquescale
        d.eq_active[self._weld] = 1
        self._appearance.apply(app_rng)  # before mj_forward: light positions enter data.light_xpos there
        mujoco.mj_forward(m, d)
        self._q_cmd = q.copy()
        self._gripper_cmd = 1.0
        self._steps = 0
        self._swipe_armed = False
        self._swipe_done = False
        self._frame_cache = None
        return self.observation()

    def clip_action(self, action: np.ndarray) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (7,):
            raise ValueError(
                f"action must have shape (7,) = {list(ACTION_NAMES)}, got {np.asarray(action).shape}"
            )
        if not np.isfinite(a).all():
            raise ValueError(f"action contains NaN or inf: {a}")
        out = a.copy()
        out[:3] = np.clip(a[:3], -self.max_translation, self.max_translation)
        out[3:6] = np.clip(a[3:6], -self.max_rotation, self.max_rotation)
        out[6] = np.clip(a[6], 0.0, 1.0)
        return out

    def apply_action(self, action: np.ndarray) -> np.ndarray:
        """Clip, then run one 1/6 s control period (IK at 120 Hz, physics at 480 Hz); returns the applied action."""
        a = self.clip_action(action)
        m, d = self.model, self.data
        cur = self.tcp_pose
        goal_rot = cur[:3, :3] @ rpy_to_matrix(a[3:6])
        goal_pos = cur[:3, 3] + cur[:3, :3] @ a[:3]
        start_pos, start_rot = self.ik.forward(self._q_cmd)
        rot_step = matrix_to_rotvec(goal_rot @ start_rot.T)
        # gripper: opening below half releases the object (it is not re-grasped)
        self._gripper_cmd = float(a[6])
        if self._gripper_cmd < 0.5 and self.grasped:
            d.eq_active[self._weld] = 0
        hw = self.task.grasp_half_width
        d.ctrl[self._finger_act] = (
            hw + (_FINGER_OPEN - hw) * (1.0 - self._gripper_cmd)
            if self.grasped
            else _FINGER_OPEN * (1.0 - self._gripper_cmd)
        )
        per_tick = N_SUBSTEPS // _IK_TICKS
        goal = None  # the target at s = 1, computed once: ticks 14-20 share it
        swipe = self.task.kind == "swipe"
        for k in range(1, _IK_TICKS + 1):
            # the target reaches the goal at 70% of the period; the servos settle in the remainder
            s = min(1.0, k / (0.7 * _IK_TICKS))
            if s < 1.0 or goal is None:
                pos = start_pos + s * (goal_pos - start_pos)
                rot = rotvec_to_matrix_unchecked(s * rot_step) @ start_rot
                if s == 1.0:
                    goal = pos, rot
            else:
                pos, rot = goal
            self._q_cmd = self.ik.step(self._q_cmd, pos, rot)
            d.ctrl[self._arm_act] = self._q_cmd
            mujoco.mj_step(m, d, per_tick)  # the same substeps as per_tick calls, in one
            if swipe:
                self._update_swipe()
        self._steps += 1
        self._frame_cache = None
        return a.astype(np.float32)

    # ------------------------------------------------------------------ observations
    def state(self) -> np.ndarray:
        tcp = self.tcp_pose
        hw = self.task.grasp_half_width
        gap = float(np.mean(self.data.qpos[self._finger_qadr]))
        lo = hw if self.grasped else 0.0
        grip = np.clip((_FINGER_OPEN - gap) / (_FINGER_OPEN - lo), 0.0, 1.0)
        return np.concatenate([tcp[:3, 3], state_rpy(tcp[:3, :3]), [grip]]).astype(np.float32)

    def _render(self, segmentation: bool = False):
        """Render the pinhole view once per control step (cached: observation, normals and mask share it)."""
        cache = self._frame_cache
        if cache is not None and cache[0] == self._steps and (cache[1] or not segmentation):
            return cache[2]
        frame = self.renderer.render(self.data, segmentation=segmentation)
        self._frame_cache = (self._steps, segmentation, frame)
        return frame

    def observation(self) -> dict:
        """``wrist`` (H,W,3) uint8, ``wrist_depth`` (H,W,1) float32 m, ``state`` (7,) float32; greenscreen adds a mask."""
        green = self.appearance == "greenscreen"
        frame = self._render(segmentation=green)
        fe = self.fisheye
        rgb = fe.remap_rgb(frame.rgb)
        depth = fe.remap_depth(frame.depth)[..., None]
        obs = {"wrist": rgb, "wrist_depth": depth.astype(np.float32), "state": self.state()}
        if green:
            mask = self._mask_from(frame)
            rgb[mask] = KEY_GREEN_RGB
            obs["wrist_background_mask"] = mask
        return obs

    def _mask_from(self, frame) -> np.ndarray:
        seg = self.fisheye.remap_nearest(frame.segmentation)
        return self._bg_lookup[seg]

    def background_mask(self) -> np.ndarray:
        """(H, W) bool: True where the wrist camera sees background (table, panel, wall, floor, distractors, sky)."""
        return self._mask_from(self._render(segmentation=True))

    def normals(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame unit normals (H, W, 3) float32 and validity (H, W) of the current wrist view.

        Computed with ``depth_to_normals`` on the pinhole render (its exact intrinsics), then remapped
        to the fisheye with nearest neighbour; both cameras share axes, so vectors are unchanged.
        """
        import torch

        from lerobot_normals.normals import depth_to_normals

        frame = self._render()
        depth = torch.from_numpy(frame.depth)[None, None]
        with one_torch_thread():
            n, valid = depth_to_normals(depth, torch.from_numpy(frame.intrinsics))
            n_hw = np.ascontiguousarray(n[0].permute(1, 2, 0).numpy())
        n_fe = self.fisheye.remap_nearest(n_hw)
        v_fe = self.fisheye.remap_nearest(valid[0, 0].numpy().astype(np.uint8)).astype(bool)
        n_fe[~v_fe] = 0.0
        return n_fe, v_fe

    def encoded_normals(self) -> np.ndarray:
        """:meth:`normals` in their stored form: uint8 (H, W, 3) round((n+1)/2*255), invalid = 0."""
        import torch

        from lerobot_normals.normals import encode_normals

        n, valid = self.normals()
        # encoded channel-first (contiguous) and transposed after: the same values, but torch's
        # channel-last reduction ran 30 ms a frame with 2 threads on a shared CPU, against 0.8 ms
        with one_torch_thread():
            chw = torch.from_numpy(n).permute(2, 0, 1).contiguous()
            q = encode_normals(chw, torch.from_numpy(valid)[None])
            return np.ascontiguousarray(q.permute(1, 2, 0).numpy())

    def render(self) -> np.ndarray:
        """RGB frame for videos (the wrist view)."""
        return self.observation()["wrist"]

    # ------------------------------------------------------------------ task logic
    def _update_swipe(self) -> None:
        if self.task.kind != "swipe" or self._swipe_done:
            return
        p, _ = self.tip_in_fixture()
        ex = self.task.extra
        inside = -p[2] >= self.task.success_depth and abs(p[1]) <= self.task.lateral_tolerance
        if not inside:
            self._swipe_armed = False
        elif p[0] <= ex["swipe_arm_x"]:
            self._swipe_armed = True
        elif self._swipe_armed and p[0] >= ex["swipe_done_x"]:
            self._swipe_done = True

    def is_success(self) -> bool:
        t = self.task
        if t.kind == "swipe":
            return self._swipe_done
        p, r = self.tip_in_fixture()
        tilt = math.degrees(math.acos(float(np.clip(r[2, 2], -1.0, 1.0))))
        return bool(-p[2] >= t.success_depth and np.hypot(p[0], p[1]) <= t.lateral_tolerance and tilt < 6.0)

    def expert_action(self) -> np.ndarray:
        """Scripted expert's next action (stateless: it recovers from any perturbation)."""
        return experts.expert_action(self)

    def close(self) -> None:
        if getattr(self, "renderer", None) is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self) -> XArmInsertionSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # renderers must be closed before interpreter teardown (EGL)
        # try/except rather than contextlib.suppress: at interpreter exit module globals may already be None
        try:  # noqa: SIM105
            self.close()
        except Exception:
            pass
