"""Datasets derived from a LeRobot dataset, which is only read: normals added, backgrounds replaced, a lower rate.

:mod:`~lerobot_normals.datasets.derived` is the machinery they share (resume after a kill, atomic
writes, PNG feature cells, exact image statistics, camera lookup); :mod:`.annotate`,
:mod:`.greenscreen` and :mod:`.downsample` are the jobs behind ``lerobot-normals annotate``,
``augment`` and ``downsample``. Importing this package imports nothing heavy.
"""
