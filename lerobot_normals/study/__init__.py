"""The robustness study: the paper's comparison grid (fusion x augmentation x task) in simulation, and its
Franka Kitchen table (rows of fusion x per-encoder pretraining, ``env=franka_kitchen``).

One concern per module:

- :mod:`.grid`: the cells of the grid, their ids and where their artefacts live;
- :mod:`.markers`: "done" marker files, written last, that make every step resumable;
- :mod:`.stats`: Wilson score intervals, pooling of episode outcomes, bootstrap intervals of mean scores;
- :mod:`.data`: the data-generation step (``lerobot-normals generate``);
- :mod:`.train`: the training step (LeRobot's ``lerobot-train`` in a subprocess);
- :mod:`.evaluate`: the evaluation step (LeRobot's eval loop in a subprocess);
- :mod:`.worker`: the subprocess entry points of training and evaluation;
- :mod:`.report`: ``study.md``, ``study.json`` and the bar plot;
- :mod:`.kitchen_report`: the kitchen study's (the paper's Table 3), with bootstrap intervals and paired rows;
- :mod:`.runner`: runs the steps in order and skips what is done; ``run_demo_study`` lives here.

Importing this package is light (no torch, LeRobot or MuJoCo).
"""

from lerobot_normals.study.grid import CONDITIONS, FUSIONS, Cell, expand_grid
from lerobot_normals.study.stats import wilson_interval

__all__ = ["CONDITIONS", "FUSIONS", "Cell", "expand_grid", "wilson_interval", "run_study", "run_demo_study"]


def __getattr__(name: str):
    if name in ("run_study", "run_demo_study"):
        from lerobot_normals.study import runner

        return getattr(runner, name)
    raise AttributeError(name)
