"""Scripted Franka Kitchen expert (a start): damped least-squares IK with gravity feed-forward, and one
grasp-or-push primitive per task, for generating demonstrations where the human ones are unreachable.

Controller (:class:`JointVelocityIK`), as the research note's feasibility study found necessary: the
env's action a sets the position target qpos + 2 a dt (dt = 0.08 s), so a joint velocity v is a = v / 2.
Each step solves damped least squares (lambda 0.05) on the ``end_effector`` site's 6-d Jacobian over the
7 arm joints for a position step capped at 0.5 m/s (a phase may set its own cap: transits 0.7, sixth
pass below) and half the orientation error, adds a null-space pull (gain 0.2) toward the home posture,
and adds the **gravity feed-forward** qfrc_bias / kp / dt: a position actuator holds q only where
kp (target - q) = qfrc_bias, and without it the arm sags. A joint at its limit that the step would push
further is taken out of the step, which is solved again over the others.

Primitives (:data:`PRIMITIVES`), from the sites and joints of gymnasium-robotics' model, all with the
gripper pointing +y as it starts (its fingers slide along world x: measured, the finger joints' axis is
(0.997, -0.075, 0.032) at the start pose):

- ``slide cabinet``: fingers closed, in front of the handle's -x side, push +x by 0.45 m;
- ``light switch``: fingers closed, on the +x side of the switch, push -x by 0.15 m;
- ``bottom burner`` / ``top burner``: grasp the knob, turn the hand 0.85 rad about +y, release;
- ``microwave``: hand pitched down 0.6 rad, grasp the handle, then **track the door**: every step the
  target is the grasp pose carried by the door 0.2 rad further open than the door is now (about its
  hinge), so the hand neither leads nor lags it; a handle that slipped out of the fingers (closed
  below 2 cm) is regrasped where it now is, twice at most; release where the door stopped (the goal
  is -0.75 rad: the score counts the door past -0.45, the arc ends past -0.5, :data:`DONE_DISTANCE`);
- ``kettle``: hand pitched down 0.7 rad, fingers closed, push it from the robot's side 0.47 m along +y
  onto the back burner. The score counts the kettle once its 7-d pose passes within 0.3 of the goal;
  where it comes to rest was not measured over seeds (0.08-0.25 from the goal for the settings
  nearest the chosen one, in the sweep that chose it; it also yaws as it slides);
- ``hinge cabinet`` (in :data:`EXPERT_TASKS` since the sixth pass, below; before, chains with it fell short):
  hand pitched up 0.5 rad, grasp the handle's bar 0.1 m below its centre, then track the right door as
  the microwave's does (a lead of 0.15 rad until 0.5 rad open, 0.4 after), the hand levelling out as it
  opens; past ~1.2 rad hold the door where it is for 2 steps, release, and back off 0.15 m along -y, the
  targets fixed at that angle (the door then stays at ~1.27 rad). With the door open (past 0.3 rad),
  ``slide cabinet`` goes round its handle's bar: out to x -0.02, in to y 0.50, then across to the push.

Measured (``benchmarks/bench_kitchen_expert.py --seeds 5``, 2026-12-17 12:50 UTC, load average 3.8, before
the transit and approach tolerances changed below;
a seed changes only the env's observation noise, the start state is fixed, so this says nothing yet
about other start states):

- each task alone: 5/5 seeds (kettle in 69 steps on average, slide cabinet 79, light switch 66,
  bottom burner 67, top burner 69, microwave 79), nothing else completed by the way;
- chains of 4, each task starting from where the last retreated, 4/4 on 5/5 seeds: kettle -> bottom
  burner -> top burner -> slide cabinet (235-236 steps), kettle -> bottom burner -> top burner ->
  light switch (224-225), bottom burner -> top burner -> light switch -> slide cabinet (226),
  microwave -> bottom burner -> top burner -> light switch (258-259), bottom burner -> top burner ->
  slide cabinet -> light switch (247); microwave -> light switch -> slide cabinet -> bottom burner
  3/4 on every seed (the 280 steps run out before the fourth).

A task's working phases (the push, the knob's turn, the door's arc) end as soon as its element is
within 0.25 of its goal (:data:`DONE_DISTANCE`; the score counts < 0.3), instead of running their
full length: over the generator's sampled 4-task orders (``bench_kitchen_expert.py --sampled 20
--noise_std 0.1``, seeds 0-19, 2026-12-17 14:50 UTC, 2-core VM, load 4-7) that took the chains that
complete all 4 within 280 steps from 9/20 to 17/20 (the three failures reach 3/4: the steps run out,
the kettle or the light switch last, after the microwave). A faster IK cap (``max_speed`` 0.7 m/s:
17/20, 1.0: 4/20, overshooting) did not help.

Phases that end on a tolerance also wait for the hand's orientation (within 0.1 rad), and the moves
to a pre-approach point may take 45 steps: with 25, the task after the microwave failed (its grasp
closed 19 cm short of the knob) and those chains reached 3/4 and 2/4.
The first version (back to the start pose between tasks, now ``return_home=True``, with longer
retreats and tighter approach tolerances) ran out of the 280 steps at 3/4 on every chain.

Where the steps go (a traced chain, seed 1, before the change below): transits take 31-45 steps at
~1.7 cm a step; the arm is force-bound there, not IK-bound (joints 1-4: damping 100 N m s/rad against
an 87 N m force limit, so < 0.87 rad/s less gravity), which is why a higher IK cap does not help. The
straight approaches ran their full 15-25 steps: the executed noise (0.1 on the action, 0.016 rad a
step a joint) moves the hand ~1 cm a step, so their 0.005-0.01 tolerances were never met. Now
transits end 0.04 from their pre-approach point and approaches take at most 10 steps (0.01), for every
task but the microwave, whose handle missed with them (it keeps 0.02, and 15 steps at 0.005). Sampled
chains (``--sampled 40 --noise_std 0.1``, 2026-12-17 15:41-15:50 UTC, load 12-14, run as four
``nice -n 19`` processes over the seeds): 35/40 as before, mean steps 237 -> 226; the failures are
now the microwave's grip slipping early in the arc (seeds 1, 5, 18, 20: door stuck at -0.26 rad in a
traced one) and seed 34 (1/4 before, 2/4 now). Baseline seeds 1 and 18 ran out of steps at 3/4, 20
slipped too, 5 passed: with the noise realisation shifting with the timing, the microwave's grasp is
marginal under noise 0.1 and is the next thing to fix (closing the gripper 6 steps instead of 4, with
or without every arc phase running its full 4 steps, did 1/4 on seeds 1, 5, 18, 20: only seed 5;
grasp and arc 2 cm nearer the robot than the handle's site, where the open hand stops in two traced
seeds: 0/4). The slip comes where the hand's orientation error has grown to 0.16-0.18 rad in the arc.

Door tracking (2026-12-18, 2-core VM beside a training cell, load 3.2-3.4, ``--sampled 40`` and
``--sampled 60 --first_seed 40``, noise 0.1). The fixed arc above (nine waypoints from -0.1 to -0.9 rad,
4 steps each) slipped when the door lagged or led the hand; traced, the failures were three things:
the grip slipping as the arc began (seed 5), the transit running out of its 45 steps 0.25 m short of
the handle after a far task, so the grasp closed on nothing 5 cm off (seeds 18, 20), and then too few
steps left (seed 1). Now the arc tracks the door with a regrasp, and every transit's cap grows with
its length (:func:`_transit_steps`: 45, or the move at 1.6 cm a step plus 5). The arc's lead: 0.1 rad
opened the door ~0.01 rad a step and ran out of its 40 steps at -0.43 (seed 1); 0.2 and 0.3 both
gave 37/40 before the transit change. With both: **seeds 0-39: 38/40 = 0.95 [0.83, 0.99]** (these
seeds were traced to tune it; 35/40 before), **seeds 40-99: 58/60 = 0.97 [0.89, 0.99]** (run once
before the transit change, 51/60, six of whose nine failures were the slide cabinet after the
microwave, its transit capped 0.35 m short; so these seeds informed that change), 96/100 over both
[0.90, 0.98]; mean 220-224 steps. Held out, seeds 100-199 (never run before the expert was frozen):
**94/100 = 0.94 [0.88, 0.97]**. Left failing among the first 100: seed 18 (microwave third, 280 steps
run out on the fourth), 34 (no microwave: kettle -> slide cabinet -> bottom burner -> top burner, 2/4),
50 and 54 (microwave last or third, 3/4).

The hinge cabinet. The env counts it when qpos[20:22] (left, right door) is within 0.3 of (0, 1.45),
i.e. the right door past ~1.15 rad (its range 0-1.57, hinge axis +z at (-0.224, 0.71, 2.6)). Its handle
(``hinge_site2``, (-0.526, 0.583, 2.6)) is a vertical bar (radius 0.022, half-length 0.16) on two standoffs
at z +-0.114; the door's face is at y 0.665, so the gap between bar and face is 6 cm. Before this, tried
at noise 0, seed 0, and failed: a hook slid in from +x between bar and door, and a grasp with the hand
rolled 90 degrees (the site stopped 7 cm short); the research note's prototype grasp slipped at 0.64-0.83.

Measured geometry (collision geoms in the ``end_effector`` site's frame, 2026-12-18): the finger pads run
from 0.06 behind the site to 0.05 past it, +-0.02 across; closed, the two fingers span +-0.033 along
their sliding axis (open: +-0.073); the hand's body spans +-0.10 along it, +-0.044 across, and starts
0.037 behind the site. By these numbers a hook in the 6 cm gap (closed fingers pointing along the door,
from its hinge side) leaves the body, 8.8 cm thick, ~4 mm inside the door's face, and carried by the
door it would point back at the robot past ~1 rad (not tried). Reach decides the rest: with the hand
level the site stops ~3 cm short of the bar at 2.6 m (y 0.553 of 0.583); pitched up 0.5 rad, 0.1 m lower
on the bar, it gets within ~1 cm. Tried on the way (the hinge alone, noise 0.1, seeds 0-19 unless said):
pushing the bar's -x side with closed fingers (lever 0.127 m; friction on the finger holds the bar, which
must slide along it): 0.00-0.10 rad in 60 steps at noise 0, seed 0. The grasp with the hand turning half
the door's angle about z: lead 0.2 8/20, 0.15 15/20 (~125 steps), 0.1 0/20 (too slow for 60 steps), 0.3
2/20; the bar slid out of the fingers' open end early in the arc (they close across the bar, and until
~0.5 rad the pull runs along them, held by friction only). Not turning, lead 0.2: 19/20; yawing the hand
0.3-0.5 rad toward +x, to put the pull across the fingers: 0-5/20 (the grasp missed); grasping 2 cm
deeper: 13/40 (the door stopped at ~1 rad). Kept pitched up, the wrist (joint 6) reaches its limit
(2.11) from ~0.9 rad and the door slows to ~0.012 rad a step; levelling out keeps it at ~1.9, though
alone it changed nothing measurable (20/20 both, mean 110 steps). Then seeds 0-39: early lead 0.15 to
0.5 rad and 0.3 after, 39/40; early lead 0.2: 34/40; the shorter approach (10 steps, 0.01) and late lead
0.4: 39/40, mean 104 steps of the ones completed (seed 33 fails throughout: the grasp misses).

Frozen (these constants), noise 0.1, ``bench_kitchen_expert.py``, 2-core VM beside a training cell:

- alone (``--sampled 100 --tasks "hinge cabinet" --k 1``): seeds 0-99 (0-39 tuned on; 2026-12-18
  06:57-07:05 UTC, load 2.0-3.6) **97/100 = 0.97 [0.92, 0.99]**, mean 104 steps (seeds 33, 46, 59
  fail; 33 ends with the door shut, the others not looked at); held out, seeds 200-299 (07:05-07:12
  UTC, load 3.5-3.6) **94/100 = 0.94 [0.88, 0.97]**, mean 105 steps;
- noise 0: completes alone from the start state (tests/envs/test_franka_kitchen.py, seed 1);
- sampled 4-task chains of all 7 tasks (``--sampled 100 --tasks all``, 840 orders): seeds 0-99 (the
  tuning seeds; 06:33-06:35 UTC, load 2.0-2.3) **69/100 = 0.69 [0.59, 0.77]**; held out, seeds 200-299
  (06:50-06:55 UTC, load 3.1-3.3) **61/100 = 0.61 [0.51, 0.70]**, mean 247 steps. Split by order: with
  the hinge cabinet in it 24/54 and 12/48, without it 45/46 and 49/52; the hinge cabinet directly
  before the slide cabinet failed all 15 (5 and 10), the slide cabinet's handle (x -0.108) being just
  +x of the open door's blade (x -0.22 to -0.13 at 1.2-1.45 rad; not traced). Below the 0.9 the
  generator needs, so the hinge stays out of :data:`EXPERT_TASKS` (its 6 tasks' 360 orders are what
  ``generate`` samples). Most failures are the 280 steps running out (at 3/4 or 2/4): the hinge takes
  ~100 steps (a ~45-step transit up to the bar, ~15 to approach and close, a ~40-step arc), the other
  tasks ~55. A retreat down below the open door's bottom edge (2.4 m) before the next task: 31/40 on
  seeds 0-39 against 30/40 without it (not kept).

Fifth pass (2026-12-18 07:28-08:10 UTC, same VM, load 2.0-3.8). Traced (seed 0, hinge -> slide cabinet):
the 5-step retreat left the open fingers round the bar, the slide cabinet closed them on it again, and
the door coasted on to 1.45-1.57 rad, its bar at the slide cabinet's pre-approach point. Now the hold,
release and retreat along -y at a fixed angle (the door stays at ~1.27), and the slide cabinet's way
round an open door (:data:`_SLIDE_ROUND_X`). Hinge -> slide cabinet pairs (seeds 0-9): the new
release with the straight approach 0/10, the way round with the hand rolled 90 degrees about y 0/10
(the forearm shut the door), not rolled 8/10 and on seeds 10-29 20/20 (a 4-step hold and 10-step
retreat). ``--sampled 100 --tasks all``: seeds 0-99 75/100 (hold 4, retreat 10) and **76/100 = 0.76
[0.67, 0.83]** (hold 2, retreat 6, kept; 69/100 before); held out, seeds 300-399 (07:58-08:09 UTC, load
3.2-3.8), **68/100 = 0.68 [0.58, 0.76]**, 31 of the 32 failures with the hinge, 29 of them out of the
280 steps. Still under 0.9, so the hinge stays out of :data:`EXPERT_TASKS`; most failures now are the
280 steps running out. The 6-task chains, re-measured after the change (``--sampled 100 --first_seed
100``, 08:10 UTC): 94/100 as before, failing the same six seeds (their plans change only with the
hinge door open past 0.3 rad). The hinge alone, after the hold and retreat: 96/100 on seeds 0-99,
92/100 held out on 200-299 (97 and 94 before).

Left then: the step budget (the hinge ~100 steps); a faster arc (the door opens ~0.03 rad a step early,
~0.02 late; a larger early lead slips) or a shorter transit; a regrasp like the microwave's; and start
states other than the env's one.

Sixth pass: the step budget (2026-12-18 08:34-09:30 UTC, 2-core VM beside a training cell, load 2.4-3.9
by ``uptime``, one ``nice -n 5`` process, noise 0.1). Traced per phase (``--tasks all`` orders, seeds 0-29:
21/30), the hinge took 107 steps on average; from the start pose its transit ran its full 45 steps with
joint 2 pinned at its lower limit (-1.76 of -1.7628) while the IK went on asking it to go further (its
action at -1 for ~38 steps, the hand ~5 mm a step for the first 20). Kept, in order:

1. the IK takes a joint at its limit (within 0.02 rad, ``_LIMIT_MARGIN``) that the step would push
   further out of the step and solves again over the others: seeds 0-29 26/30, the hinge 95 steps;
   ``--sampled 100 --tasks all`` (seeds 0-99, 08:38-08:42 UTC, load 3.9) **87/100 = 0.87 [0.79, 0.92]**
   (76 before), mean 240 steps; the 6-task chains (``--sampled 100 --first_seed 100``) 97/100 (94);
2. per-phase IK speed caps (:class:`Phase` ``speed``): the servos (kp 870 against damping 100 on joints
   1-4, a 0.11 s time constant to the 0.08 s step) make about half the commanded step, so the 0.5 m/s
   cap bound the transits (~1.7 cm a step of 4 commanded; not the force limit, as the first pass
   thought) and the hinge's arc (its lead puts the target 5-13 cm ahead; the hand made ~1 cm a step).
   Transits now 0.7 m/s, the hinge's transit to the bar 0.6 and its arc 0.8. The hinge alone (seeds
   0-29, ``--k 1``): the arc at 0.5, 0.8, 1.0, 1.2, 2.0 m/s 30/30 (mean 92 steps), 30/30 (86), 30/30
   (84), 27/30, 0/30; the late lead 0.6 instead of 0.4 changed nothing (the cap binds); its transit at
   0.6 30/30 (81), at 0.7 29/30. Chains, seeds 0-29: transits 0.5, 0.7, 0.9: 26/30, 27/30, 27/30; seeds
   0-99: every transit 0.7 with the arc at 0.5 88/100 (7 of the 12 failures the hinge's arc stalling
   after the faster transit: the grasp slips), the hinge's transit 0.5 and arc 0.8 91/100, 0.6 and 0.8
   (kept) **91/100**, mean 222 steps. The 6-task chains then 96/100, mean 202 steps (223): none out of
   steps, 3 of the 4 failures the slide cabinet's push sliding past its handle;
3. the slide cabinet's push aims 0.02 m past the handle's face along +y (``_SLIDE_PRESS``; traced, seed
   151 of the 6-task chains: aimed level, the hand fell back ~3 cm as it pushed and the door moved
   0.07 m): 6-task chains 99/100, all 7 92/100;
4. the hinge's retreat backs off 0.15 m in at most 8 steps (0.1 in 6): traced (seeds 70 and 91, hinge
   -> slide cabinet), the open fingertips, 1-3 cm from the bar, caught it as the slide cabinet's way
   round moved across and dragged the door to ~1.57 rad, its bar then in that way's path: all 7
   **94/100 = 0.94 [0.88, 0.97]** (09:14-09:18 UTC, load 3.2-3.6), mean 221 steps.

Frozen (these constants), ``bench_kitchen_expert.py``, noise 0.1:

- 4-task orders of all 7 (``--sampled 100 --tasks all``): tuning seeds 0-99 **94/100 = 0.94 [0.88,
  0.97]**; held out, seeds 300-399 (the fifth pass's held-out seeds, run once on these constants;
  09:18-09:22 UTC, load 3.1-3.3) **93/100 = 0.93 [0.86, 0.97]** (68/100 before), mean 226 steps; traced
  after, the seven failures: the hinge's arc out of its 60 steps with the door short (326, 347, 360),
  the 280 steps out on the fourth task after the hinge and another far one (332, 340, 348: the slide
  cabinet or the microwave last), and a light switch push that missed (383, no hinge in the order);
- the hinge alone (``--sampled 100 --tasks "hinge cabinet" --k 1``): seeds 0-99 (09:22-09:24 UTC, load
  3.2) **99/100 = 0.99 [0.95, 1.00]**, mean 82 steps (96/100, 105 before; seed 59 fails); seeds 200-299
  (09:24-09:26 UTC, load 3.2-3.3) **91/100 = 0.91 [0.84, 0.95]**, mean 85 steps (92/100, 105 before;
  223, 228, 230, 233, 235, 244, 273, 276, 299 fail, each with the arc out of its 60 steps: the door
  not open enough, not traced further);
- the 6 tasks without the hinge (``--sampled 100 --first_seed 100 --tasks`` the six, the orders the
  generator sampled before; 09:26-09:29 UTC, load 3.3): **99/100 = 0.99 [0.95, 1.00]**, mean 201
  steps (94/100, 223 before; seed 116 fails, its light switch), so no regression.

The held-out 0.93 is past the generator's 0.9 (its interval's lower end, 0.86, is not), so the hinge
cabinet is now in :data:`EXPERT_TASKS`: ``generate`` and the bench's default sample the 840 4-task
orders of all 7. Tried and not kept: every transit at 0.7 including the hinge's (its arc stalled after
it), the hinge's transit at 0.7 and arc at 1.2 or more (alone, above), a late lead of 0.6.

Left: the hinge's grasp, the largest single loss (9 of 100 held-out seeds alone and 3 of the 7 chain
failures, the arc stalling: a regrasp like the microwave's, not tried); chains with the hinge and
another far task (the microwave, the slide cabinet) still run out of the 280 steps (the slide
cabinet's way round after the microwave took ~50 steps to its first point, seed 63); and start states
other than the env's one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["JointVelocityIK", "Phase", "PRIMITIVES", "KitchenExpert", "EXPERT_TASKS"]

_EE_SITE = "end_effector"
_MICROWAVE_HINGE = "microwave"  # joint name; the door's hinge axis is +z through its anchor


#: the move to a task's pre-approach point ends when within its tolerance; this caps it (the arm makes
#: ~2 cm a step, and the microwave is ~0.7 m from the knobs)
_TRANSIT_STEPS = 45
_ROTATION_TOL = 0.1  # rad: a phase with a tolerance also waits for the hand's orientation
#: a transit ends this close to its pre-approach point (the approach that follows finishes the move)
_TRANSIT_TOL = 0.04
#: the straight approach to a handle or knob: at most this many steps, or until within _APPROACH_TOL
#: (the executed noise moves the hand ~1 cm a step, so a tighter tolerance is never met and the phase
#: runs its full length)
_APPROACH_STEPS = 10
_APPROACH_TOL = 0.01


#: the hand's pace in a transit (m a step, measured ~1.7 cm): a longer move than _TRANSIT_STEPS of it
#: gets more steps
_TRANSIT_PACE = 0.016


def _transit_steps(ik: JointVelocityIK, target: np.ndarray) -> int:
    """A transit's step cap: _TRANSIT_STEPS, or the steps a move that long takes at _TRANSIT_PACE, plus 5."""
    return max(_TRANSIT_STEPS, int(np.ceil(np.linalg.norm(target - ik.ee_position()) / _TRANSIT_PACE)) + 5)


#: a joint within this (rad) of its range's end is at its limit: the IK takes it out of the step when the
#: step would push it further (the start pose has joint 2 at -1.76 of -1.7628)
_LIMIT_MARGIN = 0.02


#: the IK's step cap in a transit (m/s; 0.5 elsewhere): the servos (kp 870 against damping 100 on joints
#: 1-4, a time constant of 0.11 s to the 0.08 s step) make about half the commanded step, so the hand
#: moved ~1.7 cm a step at 0.5 (4 cm commanded)
_TRANSIT_SPEED = 0.7


def _transit(
    ik: JointVelocityIK,
    target: np.ndarray,
    rotation: np.ndarray,
    gripper: float,
    tol: float = _TRANSIT_TOL,
    speed: float = _TRANSIT_SPEED,
) -> Phase:
    """The move to a task's pre-approach point: at ``speed`` (m/s), until within ``tol``, capped by length."""
    return Phase(target, rotation, gripper, _transit_steps(ik, target), tol, speed=speed)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) of the rotation between two rotation matrices."""
    return float(np.arccos(np.clip((np.trace(a @ b.T) - 1.0) / 2.0, -1.0, 1.0)))


def _rot(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, dtype=np.float64), float(angle))
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    return mat.reshape(3, 3)


class JointVelocityIK:
    """End-effector pose targets -> the env's 9-d joint-velocity actions (module docstring)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        dt: float,
        *,
        damping: float = 0.05,
        max_speed: float = 0.5,
        null_gain: float = 0.2,
    ) -> None:
        self.model, self.data, self.dt = model, data, float(dt)
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, _EE_SITE)
        if self.site < 0:
            raise ValueError(f"model has no {_EE_SITE!r} site; is it gymnasium-robotics' kitchen model?")
        self.kp = model.actuator_gainprm[:7, 0].copy()
        #: a joint this close to its range's end (rad) is at it
        self.lo = model.jnt_range[:7, 0] + _LIMIT_MARGIN
        self.hi = model.jnt_range[:7, 1] - _LIMIT_MARGIN
        self.damping, self.max_speed, self.null_gain = damping, max_speed, null_gain
        self.set_home()

    def set_home(self) -> None:
        """The current arm posture and hand orientation become the null-space target and ``R0``."""
        self.q_home = self.data.qpos[:7].copy()
        self.R0 = self.ee_rotation()

    def ee_position(self) -> np.ndarray:
        return self.data.site_xpos[self.site].copy()

    def ee_rotation(self) -> np.ndarray:
        return self.data.site_xmat[self.site].reshape(3, 3).copy()

    def action(
        self, position: np.ndarray, rotation: np.ndarray, gripper: float, max_speed: float | None = None
    ) -> np.ndarray:
        """One step toward ``position`` (m, world) and ``rotation`` (3x3); ``gripper`` +1 opens, -1 closes;
        ``max_speed`` (m/s) in place of the IK's own cap."""
        m, d = self.model, self.data
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, self.site)
        jac = np.vstack([jacp[:, :7], jacr[:, :7]])
        dp = np.asarray(position, dtype=np.float64) - d.site_xpos[self.site]
        cap = (self.max_speed if max_speed is None else max_speed) * self.dt
        if np.linalg.norm(dp) > cap:
            dp *= cap / np.linalg.norm(dp)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (rotation @ self.ee_rotation().T).reshape(-1))
        rot_err = np.zeros(3)
        mujoco.mju_quat2Vel(rot_err, quat, 1.0)
        err = np.concatenate([dp, 0.5 * rot_err])
        q = d.qpos[:7]
        free = np.ones(7, dtype=bool)
        # a joint at its limit that the step would push further is taken out, and the step re-solved
        for _ in range(2):
            jf = jac * free
            jjt = jf @ jf.T + self.damping**2 * np.eye(6)
            dq = jf.T @ np.linalg.solve(jjt, err)
            null = np.diag(free.astype(np.float64)) - jf.T @ np.linalg.solve(jjt, jf)
            dq += null @ (self.null_gain * (self.q_home - q))
            stuck = free & (((q <= self.lo) & (dq < 0)) | ((q >= self.hi) & (dq > 0)))
            if not stuck.any():
                break
            free &= ~stuck
        velocity = dq / self.dt + d.qfrc_bias[:7] / self.kp / self.dt  # gravity feed-forward
        out = np.empty(9)
        out[:7] = velocity / 2.0
        out[7:] = gripper
        return np.clip(out, -1.0, 1.0).astype(np.float32)


@dataclass
class Phase:
    """Go to ``position`` with ``rotation`` and ``gripper`` for at most ``steps`` steps (or until within ``tol``)."""

    position: np.ndarray
    rotation: np.ndarray
    gripper: float
    steps: int
    tol: float = 0.0
    #: a working phase of this task (a push, a turn, the door's arc): it and the task's later working
    #: phases end as soon as the task's element is within :data:`DONE_DISTANCE` of its goal
    task: str | None = None
    #: a target that moves with the scene: called every step for the (position, rotation) to go to, in
    #: place of the fixed ``position`` and ``rotation`` (the door's handle along its arc)
    follow: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None
    #: checked every step: phases to run first when the phase cannot go on (the door's handle slipped
    #: out of the fingers: open, approach it where it is now, close), after which this phase restarts
    retry: Callable[[], list[Phase] | None] | None = None
    #: the IK's position step cap for this phase (m/s; None: the IK's ``max_speed``)
    speed: float | None = None

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        return self.follow() if self.follow is not None else (self.position, self.rotation)


#: a task's work ends here: gymnasium-robotics counts it below 0.3 (on a qpos with observation noise),
#: so 0.25 leaves a margin
DONE_DISTANCE = 0.25


def task_distance(data: mujoco.MjData, task: str) -> float:
    """L2 distance of ``task``'s element from its goal, as gymnasium-robotics' completion test measures it."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    return float(np.linalg.norm(data.qpos[OBS_ELEMENT_INDICES[task]] - OBS_ELEMENT_GOALS[task]))


def _site(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    return data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)].copy()


#: the hinge cabinet's right door open past this (rad): its handle's bar then stands at the slide
#: cabinet's pre-approach point, and :func:`_slide_cabinet` goes round it (traced: seed 0, hinge -> slide)
_HINGE_OPEN = 0.3
#: that way round: out to this x (m, world; the bar's +x end is at -0.11 with the door at 1.45 rad), in
#: along +y to _SLIDE_ROUND_Y, then -x to the push point's x, fingers open until off the bar (the hand
#: rolled 90 degrees about y, +-0.044 m wide along x instead of +-0.10: 0/10 of hinge -> slide cabinet
#: pairs, the forearm hitting the door; rolled -90 degrees 7/10; not rolled 8/10 and then 20/20)
_SLIDE_ROUND_X = -0.02
#: the slide cabinet's push aims this far (m) past the handle's face along +y, so the fingers press on it:
#: aimed level with it, the hand fell back ~3 cm along -y as it pushed and slid past the handle (traced:
#: seed 151 of the 6-task chains, the door moved 0.07 m)
_SLIDE_PRESS = 0.02
_SLIDE_ROUND_Y = 0.50


def _slide_cabinet(ik: JointVelocityIK) -> list[Phase]:
    h = _site(ik.model, ik.data, "slide_site") + np.array([-0.05, -0.05, 0.0])
    r = ik.R0
    m, d = ik.model, ik.data
    hinge = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, _HINGE)]
    if float(d.qpos[hinge]) > _HINGE_OPEN:  # round the open hinge door's bar
        a = np.array([_SLIDE_ROUND_X, 0.33, h[2]])
        b = np.array([_SLIDE_ROUND_X, _SLIDE_ROUND_Y, h[2]])
        c = np.array([h[0], _SLIDE_ROUND_Y, h[2]])
        way_in = [
            _transit(ik, a, r, 1.0, _TRANSIT_TOL),  # open: off the door's bar
            Phase(b, r, -1.0, 15, 0.03),
            Phase(c, r, -1.0, 15, 0.02),
        ]
    else:
        way_in = [_transit(ik, h + [0, -0.15, 0], r, -1.0, _TRANSIT_TOL)]
    return [
        *way_in,
        Phase(h, r, -1.0, _APPROACH_STEPS, _APPROACH_TOL),
        Phase(h + [0.45, _SLIDE_PRESS, 0], r, -1.0, 25, 0.01, task="slide cabinet"),
        Phase(h + [0.45, -0.15, 0], r, -1.0, 5, 0.02),
    ]


def _light_switch(ik: JointVelocityIK) -> list[Phase]:
    h = _site(ik.model, ik.data, "light_site") + np.array([0.05, -0.015, 0.0])
    r = ik.R0
    return [
        _transit(ik, h + [0, -0.15, 0], r, -1.0, _TRANSIT_TOL),
        Phase(h, r, -1.0, _APPROACH_STEPS, _APPROACH_TOL),
        Phase(h + [-0.15, 0, 0], r, -1.0, 25, 0.01, task="light switch"),
        Phase(h + [-0.15, -0.15, 0], r, -1.0, 5, 0.02),
    ]


def _knob(site: str, task: str) -> Callable[[JointVelocityIK], list[Phase]]:
    def plan(ik: JointVelocityIK) -> list[Phase]:
        h = _site(ik.model, ik.data, site)
        r, turned = ik.R0, _rot((0, 1, 0), 0.85) @ ik.R0
        return [
            _transit(ik, h + [0, -0.15, 0], r, 1.0, _TRANSIT_TOL),
            Phase(h, r, 1.0, _APPROACH_STEPS, _APPROACH_TOL),
            Phase(h, r, -1.0, 4),
            Phase(h, turned, -1.0, 12, task=task),
            Phase(h, turned, 1.0, 3),
            Phase(h + [0, -0.12, 0], turned, 1.0, 5),
        ]

    return plan


#: the door's arc is tracked this far (rad) ahead of the door's current angle (~6 cm at the handle),
#: for at most _ARC_STEPS steps: 0.1 opened the door ~0.01 rad a step, too slow for 280 steps
_ARC_LEAD = 0.2
_ARC_STEPS = 40
#: fingers closer than this (m, both together) hold nothing: they close to ~0.044 on the handle
_EMPTY_GRIP = 0.02
#: regrasps of a handle that slipped, per microwave attempt
_REGRASPS = 2
#: the microwave's pre-approach point, from its handle (m, world, the door closed)
_MICROWAVE_STANDOFF = np.array([0.0, -0.15, 0.05])


class _Door:
    """A door hinged about +z through its joint's anchor (the microwave's, the hinge cabinet's): how far
    it has turned since the plan was made, and where it carries a point at a given angle."""

    def __init__(self, ik: JointVelocityIK, joint_name: str) -> None:
        m, d = ik.model, ik.data
        joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint_name)
        self.data, self.qadr = d, m.jnt_qposadr[joint]
        self.anchor, self.start = d.xanchor[joint].copy(), float(d.qpos[self.qadr])

    def opened(self) -> float:
        """The door's angle now, less its angle when the plan was made (rad)."""
        return float(self.data.qpos[self.qadr]) - self.start

    def carry(self, point: np.ndarray, angle: float) -> np.ndarray:
        """``point`` (given at the plan's angle) where the door carries it ``angle`` rad further on."""
        return self.anchor + _rot((0, 0, 1), angle) @ (point - self.anchor)


def _microwave(ik: JointVelocityIK) -> list[Phase]:
    m, d = ik.model, ik.data
    door = _Door(ik, _MICROWAVE_HINGE)
    h = _site(m, d, "microhandle_site")
    pitched = _rot((1, 0, 0), -0.6) @ ik.R0

    def on_door(lead: float) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
        """The grasp pose carried by the door, ``lead`` rad further open than the door is now (it opens
        toward negative angles, about +z through its hinge's anchor)."""

        def target() -> tuple[np.ndarray, np.ndarray]:
            angle = door.opened() - lead
            return door.carry(h, angle), _rot((0, 0, 1), angle) @ pitched

        return target

    def standoff() -> tuple[np.ndarray, np.ndarray]:
        """The pre-approach pose, carried by the door as it is now."""
        angle = door.opened()
        return door.carry(h + _MICROWAVE_STANDOFF, angle), _rot((0, 0, 1), angle) @ pitched

    retries = [_REGRASPS]

    def regrasp() -> list[Phase] | None:
        if d.qpos[7] + d.qpos[8] > _EMPTY_GRIP or retries[0] == 0:
            return None
        retries[0] -= 1
        return [
            Phase(h, pitched, 1.0, 8, 0.03, follow=standoff),
            Phase(h, pitched, 1.0, 12, 0.01, follow=on_door(0.0)),
            Phase(h, pitched, -1.0, 4, follow=on_door(0.0)),
        ]

    return [
        # the door's handle needs the tight transit and approach (with the others' 0.04 and 0.01, it missed)
        _transit(ik, h + _MICROWAVE_STANDOFF, pitched, 1.0, 0.02),
        Phase(h, pitched, 1.0, 15, 0.005),
        Phase(h, pitched, -1.0, 4),
        Phase(h, pitched, -1.0, _ARC_STEPS, task="microwave", follow=on_door(_ARC_LEAD), retry=regrasp),
        Phase(h, pitched, 1.0, 3, follow=on_door(0.0)),
    ]


#: the hinge cabinet's right door (joint name; it opens toward positive angles, about +z through its anchor)
_HINGE = "right_hinge_cabinet"
#: the grasp on its handle, a vertical bar at 2.6 m: the hand pitched up this much (rad; with the hand
#: level the site stopped 3 cm short of the bar, at the arm's reach), this far (m) below the bar's centre
#: (the bar reaches 0.16 m either way); the fingers close across the bar, along x
_HINGE_PITCH = 0.5
_HINGE_DROP = 0.1
#: the arc's lead (rad, as the microwave's): _HINGE_LEAD_EARLY until the door is _HINGE_SWITCH open, while
#: the door pulls the bar out of the fingers' open end and only friction holds it (0.2 slipped in 6 of 40
#: seeds, alone, noise 0.1), then _HINGE_LEAD, once the pull runs across the fingers
_HINGE_LEAD_EARLY = 0.15
_HINGE_SWITCH = 0.5
_HINGE_LEAD = 0.4
#: the hand levels out as the door opens, fully at 1/_HINGE_UNPITCH rad (kept pitched up, the wrist,
#: joint 6, reached its limit at ~0.9 rad); it does not turn with the door (turned half the door's angle,
#: it pulled the bar out of the fingers: 8 of 20 seeds alone, noise 0.1)
_HINGE_UNPITCH = 0.7
_HINGE_STEPS = 60
#: the IK's step cap (m/s) in the transit to the bar (at 0.7 the arc that followed stalled in 1 of 30
#: seeds alone, from the start pose; 0.6 30/30, mean 81 steps against 86 at 0.5) and in the arc (the lead
#: puts the target 5-13 cm ahead, so the cap binds: 0.8 30/30, mean 86 steps against 92 at 0.5; 1.0 30/30,
#: 84; 1.2 27/30; 2.0 0/30)
_HINGE_TRANSIT_SPEED = 0.6
_HINGE_ARC_SPEED = 0.8
#: after the arc the closed hand holds the door where it is for this many steps, then opens and backs
#: off _HINGE_BACK along world -y (the fingers slide off the bar's end) for at most _HINGE_RETREAT_STEPS,
#: the target fixed at that angle: released at once and backed off along the door's normal following
#: it, the door coasted and was dragged from ~1.3 to 1.45-1.57 rad, and the fingers, still round the bar,
#: caught it again when the next task closed them (traced: seed 0, hinge -> slide cabinet); now it stays
#: at ~1.27
_HINGE_BRAKE_STEPS = 2
_HINGE_RETREAT_STEPS = 8
#: how far the retreat backs off (m): from 0.1 the open fingertips were ~1-3 cm from the bar, caught it as
#: the slide cabinet's way round moved across, and dragged the door to ~1.57 rad, its bar then in that way's
#: path (traced: seeds 70 and 91, hinge -> slide cabinet; with 6 steps and 0.1 m, 92/100 against 94/100)
_HINGE_BACK = 0.15


def _hinge_cabinet(ik: JointVelocityIK) -> list[Phase]:
    m, d = ik.model, ik.data
    door = _Door(ik, _HINGE)
    h = _site(m, d, "hinge_site2") + np.array([0.0, 0.0, -_HINGE_DROP])
    pitched = _rot((1, 0, 0), _HINGE_PITCH) @ ik.R0

    def grasp(angle: float) -> np.ndarray:
        """The grasp point carried by the door ``angle`` rad open."""
        return door.carry(h, angle)

    def hand(angle: float) -> np.ndarray:
        """The hand's rotation with the door ``angle`` rad open: pitched up, levelling out as it opens."""
        return _rot((1, 0, 0), -_HINGE_PITCH * min(1.0, _HINGE_UNPITCH * max(angle, 0.0))) @ pitched

    def arc() -> tuple[np.ndarray, np.ndarray]:
        """The grasp point where the door carries it a lead further open than it is now
        (_HINGE_LEAD_EARLY while less than _HINGE_SWITCH open, then _HINGE_LEAD)."""
        angle = door.opened()
        return grasp(angle + (_HINGE_LEAD_EARLY if angle < _HINGE_SWITCH else _HINGE_LEAD)), hand(angle)

    held: list[float] = []

    def held_at(back: float = 0.0) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
        """The grasp point (``back`` m nearer the robot, along world -y: the fingers slide off the bar's
        end) at the door's angle as the brake began, fixed: the closed hand stops the door there, and the
        retreat does not follow it."""

        def target() -> tuple[np.ndarray, np.ndarray]:
            if not held:
                held.append(door.opened())
            return grasp(held[0]) + [0.0, -back, 0.0], hand(held[0])

        return target

    pre = h + np.array([0.0, -0.12, 0.0])
    return [
        _transit(ik, pre, pitched, 1.0, 0.02, speed=_HINGE_TRANSIT_SPEED),
        Phase(h, pitched, 1.0, _APPROACH_STEPS, _APPROACH_TOL),
        Phase(h, pitched, -1.0, 4),
        Phase(h, pitched, -1.0, _HINGE_STEPS, task="hinge cabinet", follow=arc, speed=_HINGE_ARC_SPEED),
        Phase(h, pitched, -1.0, _HINGE_BRAKE_STEPS, follow=held_at()),
        Phase(h, pitched, 1.0, 3, follow=held_at()),
        Phase(h, pitched, 1.0, _HINGE_RETREAT_STEPS, 0.02, follow=held_at(back=_HINGE_BACK)),
    ]


def _kettle(ik: JointVelocityIK) -> list[Phase]:
    m, d = ik.model, ik.data
    k = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "kettle")].copy() + np.array([-0.02, 0.0, 0.11])
    pitched = _rot((1, 0, 0), -0.7) @ ik.R0
    return [  # push it from behind (the robot's side) onto the back burner, fingers closed
        _transit(ik, k + [0, -0.25, 0.1], pitched, -1.0, _TRANSIT_TOL),
        Phase(k + [0, -0.17, 0], pitched, -1.0, _APPROACH_STEPS, _APPROACH_TOL),
        Phase(k + [0.04, 0.30, 0], pitched, -1.0, 40, 0.01, task="kettle"),
        Phase(k + [0.04, 0.10, 0.1], pitched, -1.0, 8, 0.02),
    ]


PRIMITIVES: dict[str, Callable[[JointVelocityIK], list[Phase]]] = {
    "kettle": _kettle,
    "slide cabinet": _slide_cabinet,
    "light switch": _light_switch,
    "bottom burner": _knob("knob2_site", "bottom burner"),
    "top burner": _knob("knob4_site", "top burner"),
    "microwave": _microwave,
    "hinge cabinet": _hinge_cabinet,
}
#: the tasks ``generate`` samples 4-task orders from: all 7 (840 orders) since the sixth pass (module
#: docstring), the hinge cabinet's held-out chains past the 0.9 it needs
EXPERT_TASKS: tuple[str, ...] = tuple(PRIMITIVES)


class KitchenExpert:
    """Runs the primitives of ``tasks`` in order; each starts from wherever the last one retreated to
    (``return_home=True`` goes back to the start pose between tasks, which costs ~25 steps each).

    ``model``/``data``/``dt``: the kitchen's (``FrankaKitchenEnv.model``, ``.data``, 0.08). Build it right
    after ``reset``: the start pose is the home posture. ``action()`` gives the next action; ``done``
    turns true when every phase has run.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        dt: float,
        tasks: list[str],
        *,
        return_home: bool = False,
        end_work_when_done: bool = True,
    ) -> None:
        unknown = [t for t in tasks if t not in PRIMITIVES]
        if unknown:
            raise ValueError(f"tasks: no primitive for {unknown}; the expert has {list(PRIMITIVES)}")
        self.ik = JointVelocityIK(model, data, dt)
        self.home = self.ik.ee_position()
        self.tasks = list(tasks)
        self.return_home = return_home
        self.end_work_when_done = end_work_when_done
        self._phases: list[Phase] = []
        self._steps_in_phase = 0
        self.done = False
        #: the task whose phases run now (None before the first and after the last)
        self.task: str | None = None

    def _next_phase(self) -> Phase | None:
        while not self._phases:
            if not self.tasks:
                return None
            task = self.task = self.tasks.pop(0)
            self._phases = PRIMITIVES[task](self.ik)
            if self.tasks and self.return_home:  # back to the start pose before the next task
                self._phases.append(Phase(self.home, self.ik.R0, -1.0, 25, 0.02))
        return self._phases[0]

    def action(self) -> np.ndarray:
        phase = self._next_phase()
        if phase is None:
            self.done, self.task = True, None
            return self.ik.action(self.ik.ee_position(), self.ik.ee_rotation(), -1.0)
        if phase.retry is not None and (first := phase.retry()):
            self._phases[0:0] = first
            self._steps_in_phase = 0
            phase = first[0]
        position, rotation = phase.target()
        out = self.ik.action(position, rotation, phase.gripper, phase.speed)
        self._steps_in_phase += 1
        reached = (
            phase.tol > 0
            and np.linalg.norm(self.ik.ee_position() - position) < phase.tol
            and _angle(rotation, self.ik.ee_rotation()) < _ROTATION_TOL
        )
        if (
            phase.task is not None
            and self.end_work_when_done
            and task_distance(self.ik.data, phase.task) < DONE_DISTANCE
        ):
            while self._phases and self._phases[0].task == phase.task:  # the task is done: on to the retreat
                self._phases.pop(0)
            self._steps_in_phase = 0
        elif reached or self._steps_in_phase >= phase.steps:
            self._phases.pop(0)
            self._steps_in_phase = 0
        return out
