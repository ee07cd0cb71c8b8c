"""Datasets derived from a LeRobot dataset, which is only read: normals added, backgrounds replaced, a lower rate.

:mod:`~lerobot_normals.datasets.derived` is the machinery they share (resume after a kill, atomic
writes, PNG feature cells, exact image statistics, camera lookup); :mod:`.annotate`,
:mod:`.greenscreen` and :mod:`.downsample` are the jobs behind ``lerobot-normals annotate``,
``augment`` and ``downsample``; :mod:`.digest` is a content digest of any dataset (the frames decoded,
so equal frames in unequal file bytes agree); :mod:`.parts` writes a new dataset in parts that a kill
does not lose, joined by LeRobot's ``aggregate_datasets`` (the kitchen render, hours long). Importing
this package imports nothing heavy.
"""
