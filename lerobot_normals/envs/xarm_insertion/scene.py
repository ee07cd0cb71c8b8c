"""MJCF for the xArm 7 insertion scene, built from primitives and the published link offsets.

Why primitives: no xArm mesh with a compatible licence is installable from a registry; the wrist camera
mostly sees the fingers, the held object and the fixture, which are boxes on the real hardware too. The
arm is kinematically exact (``kinematics.JOINT_ORIGINS``), has the real joint limits and torque limits,
position servos with gravity compensation (``gravcomp`` on every arm body) and no self-collision. Only
the held object collides (with the fixture, panel and table), which keeps contacts cheap and stable.
"""

from __future__ import annotations

import math

import numpy as np

from lerobot_normals.envs.xarm_insertion.appearance import texture_assets_xml
from lerobot_normals.envs.xarm_insertion.kinematics import (
    JOINT_LIMITS,
    JOINT_ORIGINS,
    JOINT_TORQUE_LIMITS,
    TCP_OFFSET,
)
from lerobot_normals.envs.xarm_insertion.tasks import Box, TaskSpec

__all__ = ["CONTROL_HZ", "N_SUBSTEPS", "TIMESTEP", "CAMERA", "build_scene_xml", "N_DISTRACTORS"]

CONTROL_HZ = 6
N_SUBSTEPS = 80
TIMESTEP = 1.0 / (CONTROL_HZ * N_SUBSTEPS)  # 2.08 ms
N_DISTRACTORS = 4

#: wrist camera pose in the flange frame: position [m] and tilt towards the tool axis [rad]
CAMERA = {"pos": (0.0, 0.068, TCP_OFFSET[2] - 0.07), "tilt": math.radians(26.0)}

_KP = (3000.0, 3000.0, 2000.0, 2000.0, 1500.0, 1000.0, 1000.0)
_LINK_RADIUS = (0.055, 0.05, 0.05, 0.045, 0.045, 0.04, 0.04)
_CONTACT = 'condim="4" friction="0.4 0.02 0.001" solref="0.005 1" solimp="0.95 0.99 0.001"'


def _f(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _quat_rot_x(angle: float) -> str:
    return _f((math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0))


def _boxes(
    boxes: tuple[Box, ...] | list[Box], prefix: str, colours: dict[str, str], collide: bool
) -> list[str]:
    col = f'contype="1" conaffinity="1" {_CONTACT}' if collide else 'contype="0" conaffinity="0"'
    return [
        f'<geom name="{prefix}{i}" type="box" pos="{_f(b.center)}" size="{_f(b.half)}" rgba="{colours[b.role]}" {col}/>'
        for i, b in enumerate(boxes)
    ]


def _arm_xml(task: TaskSpec) -> str:
    """Nested link bodies; each link draws a capsule from its joint to the next joint origin."""
    visual = 'contype="0" conaffinity="0"'
    lines: list[str] = []
    for i, ((pos, rx), (lo, hi)) in enumerate(zip(JOINT_ORIGINS, JOINT_LIMITS, strict=True)):
        n = i + 1
        lines.append(f'<body name="link{n}" pos="{_f(pos)}" quat="{_quat_rot_x(rx)}" gravcomp="1">')
        lines.append(
            f'<joint name="joint{n}" type="hinge" axis="0 0 1" range="{lo:.10g} {hi:.10g}" armature="0.1" damping="2" frictionloss="0.5"/>'
        )
        lines.append('<inertial pos="0 0 0" mass="1.5" diaginertia="0.006 0.006 0.003"/>')
        r = _LINK_RADIUS[i]
        lines.append(f'<geom type="cylinder" size="{r:.3g} {r * 0.9:.3g}" rgba="0.92 0.92 0.92 1" {visual}/>')
        if n < 7:
            nxt, nrx = JOINT_ORIGINS[i + 1]
            if np.linalg.norm(nxt) > 1e-6:
                lines.append(
                    f'<geom type="capsule" fromto="0 0 0 {_f(nxt)}" size="{r * 0.8:.3g}" rgba="0.85 0.85 0.87 1" {visual}/>'
                )
    lines.append(_gripper_xml(task))
    lines.append("</body>" * 7)
    return "\n".join(lines)


def _gripper_xml(task: TaskSpec) -> str:
    visual = 'contype="0" conaffinity="0"'
    tcp = TCP_OFFSET[2]
    tilt = CAMERA["tilt"]
    cx, cy, cz = CAMERA["pos"]
    # OpenCV camera axes in the flange frame: Rx(tilt) looks along the tool z, tipped towards the axis (-y)
    x_cv = np.array([1.0, 0.0, 0.0])
    y_cv = np.array([0.0, math.cos(tilt), math.sin(tilt)])
    # MuJoCo camera: +x right, +y up (= -y_cv), looks along -z
    cam_xyaxes = _f(np.concatenate([x_cv, -y_cv]))
    hw = task.grasp_half_width
    lines = [
        f'<geom type="cylinder" size="0.038 0.008" pos="0 0 0.008" rgba="0.3 0.3 0.32 1" {visual}/>',
        f'<geom name="gripper_body" type="box" size="0.03 0.045 0.0385" pos="0 0 0.0535" rgba="0.2 0.2 0.22 1" {visual}/>',
        f'<geom type="box" size="0.014 0.012 0.012" pos="{cx:.4g} {cy:.4g} {cz - 0.014:.4g}" rgba="0.1 0.1 0.1 1" {visual}/>',
        f'<geom type="box" size="0.01 0.012 0.004" pos="{cx:.4g} {cy - 0.02:.4g} {cz - 0.03:.4g}" rgba="0.1 0.1 0.1 1" {visual}/>',
        f'<camera name="wrist" pos="{cx:.4g} {cy:.4g} {cz:.4g}" xyaxes="{cam_xyaxes}" fovy="90"/>',
        f'<site name="tcp" pos="0 0 {tcp:.4g}" size="0.002" rgba="1 0 0 1" group="4"/>',
    ]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        lines.append(f'<body name="{side}_finger" pos="0 0 0" gravcomp="1">')
        lines.append(
            f'<joint name="{side}_finger_joint" type="slide" axis="0 {sign:g} 0" range="{hw:.5g} 0.0425" damping="5" armature="0.01"/>'
        )
        lines.append('<inertial pos="0 0 0.13" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>')
        lines.append(
            f'<geom type="box" size="0.009 0.0035 0.045" pos="0 {sign * 0.0035:.5g} {tcp - 0.035:.4g}" rgba="0.12 0.12 0.12 1" {visual}/>'
        )
        lines.append("</body>")
    return "\n".join(lines)


def build_scene_xml(task: TaskSpec) -> str:
    """The full MJCF for one task. Fixture and distractors are mocap bodies placed at reset."""
    colours = {
        "object": "0.93 0.93 0.9 1" if task.name != "card_swipe" else "0.15 0.3 0.75 1",
        "metal": "0.75 0.7 0.45 1" if task.name == "plug_in_socket" else "0.72 0.72 0.75 1",
        "fixture": "0.95 0.95 0.92 1" if task.name == "plug_in_socket" else "0.2 0.2 0.22 1",
        "part": "0.5 0.5 0.5 1",
    }
    ph = task.panel_half
    fixture_bottom = -task.fixture_height
    distractors = []
    shapes = (
        'type="box" size="0.025 0.02 0.03"',
        'type="cylinder" size="0.025 0.04"',
        'type="sphere" size="0.03"',
        'type="box" size="0.05 0.015 0.012"',
    )
    for i in range(N_DISTRACTORS):
        distractors.append(
            f'<body name="distractor{i}" mocap="true" pos="0 0 -3"><geom name="distractor{i}" {shapes[i % 4]} '
            f'material="mat_distractor" contype="0" conaffinity="0"/></body>'
        )
    actuators = [
        f'<position name="act{n}" joint="joint{n}" kp="{_KP[n - 1]:g}" dampratio="1" forcerange="{-JOINT_TORQUE_LIMITS[n - 1]:g} {JOINT_TORQUE_LIMITS[n - 1]:g}" ctrlrange="{JOINT_LIMITS[n - 1][0]:.10g} {JOINT_LIMITS[n - 1][1]:.10g}"/>'
        for n in range(1, 8)
    ]
    for side in ("left", "right"):
        actuators.append(
            f'<position name="{side}_finger" joint="{side}_finger_joint" kp="300" dampratio="1" ctrlrange="0 0.0425" forcerange="-20 20"/>'
        )
    return f"""
<mujoco model="xarm7_{task.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP:.8g}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <statistic extent="1.0" center="0.4 0 0.2"/>
  <visual>
    <global offwidth="1024" offheight="1024"/>
    <quality shadowsize="2048" offsamples="4"/>
    <map znear="0.004" zfar="20"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.3 0.3 0.3" specular="0.05 0.05 0.05"/>
  </visual>
  <asset>
    {texture_assets_xml()}
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.6 1.6" dir="0.1 0.4 -1" diffuse="0.6 0.6 0.6" castshadow="true"/>
    <light name="fill" pos="0.8 0.7 1.2" dir="-0.4 -0.5 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 0.1" pos="0 0 -0.75" material="mat_floor" contype="0" conaffinity="0"/>
    <geom name="table" type="box" size="0.6 0.8 0.02" pos="0.35 0 -0.02" material="mat_table" contype="1" conaffinity="1" {_CONTACT}/>
    <geom name="wall" type="box" size="0.02 2 1.2" pos="1.2 0 0.3" material="mat_wall" contype="0" conaffinity="0"/>
    <body name="link_base" pos="0 0 0">
      <geom type="cylinder" size="0.06 0.06" pos="0 0 0.06" rgba="0.92 0.92 0.92 1" contype="0" conaffinity="0"/>
      {_arm_xml(task)}
    </body>
    <body name="object" pos="0.45 0 0.3">
      <freejoint name="object_free"/>
      <inertial pos="0 0 0.02" mass="{task.object_mass:g}" diaginertia="2e-6 2e-6 2e-6"/>
      {chr(10).join(_boxes(task.object_boxes, "object", colours, True))}
      <site name="object_tip" pos="0 0 0" size="0.001" group="4"/>
    </body>
    <body name="fixture" mocap="true" pos="{_f(task.fixture_pos)}">
      {chr(10).join(_boxes(task.fixture_boxes, "fixture", colours, True))}
      <geom name="panel" type="box" size="{_f(ph)}" pos="0 0 {fixture_bottom - ph[2]:.5g}" material="mat_panel" contype="1" conaffinity="1" {_CONTACT}/>
      <site name="fixture_entrance" pos="0 0 0" size="0.001" group="4"/>
    </body>
    {chr(10).join(distractors)}
  </worldbody>
  <equality>
    <weld name="grasp" body1="link7" body2="object" solref="0.01 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <actuator>
    {chr(10).join(actuators)}
  </actuator>
</mujoco>
"""
