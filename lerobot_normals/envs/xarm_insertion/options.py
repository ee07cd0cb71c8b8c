"""The insertion scene's settings, declared once: ``--env.*`` of ``--env.type=xarm_insertion`` and the flat
flags of ``lerobot-normals generate`` both inherit :class:`SceneOptions`, so the demos a user generates and
the env a policy is evaluated in take the same names, defaults and checks (they were two copies, which
had begun to drift: the generator did not check ``image_size`` or ``render_profile`` up front).

:meth:`SceneOptions.check` refuses a bad value at config time, naming the flag, so a CLI exits 2 with
one line instead of failing inside the sim (through the sim modules' own checks);
:meth:`SceneOptions.scene_kwargs` gives the gym env its keyword arguments (the same names, millimetres),
:meth:`SceneOptions.sim_kwargs` gives :class:`~lerobot_normals.envs.xarm_insertion.sim.XArmInsertionSim`
its own (millimetres converted to its metres), the one place that conversion is made.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

__all__ = ["SceneOptions"]


@dataclass
class SceneOptions:
    appearance: str = "train"
    image_size: int = 128
    # "fast" (no shadows, reflections or multisampling: 15-20x cheaper on a CPU) or "default"
    render_profile: str = "fast"
    geometry_shift: bool = False
    # the geometry shift draws each component's magnitude in [lo, hi] x the task's shift range: [0, 1] is
    # the whole range, [1, 1.5] strictly beyond it (every component at once)
    shift_range: list[float] = field(default_factory=lambda: [0.0, 1.0])
    # the start box's frame: "fixture" (follows a shifted fixture, so the start state tells where it is) or
    # "nominal" (the nominal fixture's frame: only the image can tell a shift)
    start_frame: str = "fixture"
    # half range of the fixture's x/y offset under the geometry shift, in mm (None: the task's own, 15)
    shift_xy_mm: float | None = None
    # gap between the held object and its opening, per side, in mm (None: the task's own, 0.9 / 0.5 / 1.12)
    clearance_mm: float | None = None
    distractors: bool = False

    def check(self, task: str | None) -> None:
        """Refuse an unknown task, appearance or profile, a size or range out of bounds, naming the flag."""
        # here, not at the top: the CLIs' configs import this module, and the sim loads MuJoCo
        from lerobot_normals.envs.rendering import check_render_profile
        from lerobot_normals.envs.xarm_insertion.appearance import check_appearance
        from lerobot_normals.envs.xarm_insertion.fisheye import MAX_IMAGE_SIZE, MIN_IMAGE_SIZE
        from lerobot_normals.envs.xarm_insertion.sim import check_shift_range, check_start_frame
        from lerobot_normals.envs.xarm_insertion.tasks import get_task

        # an unknown task, or a clearance or an offset range out of range, named by get_task
        get_task(task, *self._metres())
        check_appearance(self.appearance)
        if not MIN_IMAGE_SIZE <= int(self.image_size) <= MAX_IMAGE_SIZE:
            raise ValueError(
                f"image_size must be in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}], got {self.image_size}"
            )
        check_render_profile(self.render_profile)
        check_shift_range(self.shift_range)
        check_start_frame(self.start_frame)

    def _metres(self) -> tuple[float | None, float | None]:
        """(clearance, shift_xy) in metres, as the sim takes them."""
        return (
            None if self.clearance_mm is None else self.clearance_mm / 1000.0,
            None if self.shift_xy_mm is None else self.shift_xy_mm / 1000.0,
        )

    def scene_kwargs(self) -> dict[str, Any]:
        """These settings by their own names (millimetres), as the gym env's keyword arguments."""
        out = {f.name: getattr(self, f.name) for f in fields(SceneOptions)}
        out["image_size"], out["shift_range"] = int(self.image_size), list(self.shift_range)
        return out

    def sim_kwargs(self) -> dict[str, Any]:
        """:class:`XArmInsertionSim`'s keyword arguments for these settings (after its ``task``)."""
        clearance, shift_xy = self._metres()
        return {
            "appearance": self.appearance,
            "image_size": int(self.image_size),
            "render_profile": self.render_profile,
            "geometry_shift": self.geometry_shift,
            "shift_range": tuple(self.shift_range),
            "start_frame": self.start_frame,
            "shift_xy": shift_xy,
            "clearance": clearance,
            "distractors": self.distractors,
        }
