"""``charanim batch``: many characters times many motions as one Dask task graph.

:mod:`~charanim_usd.batch.manifest` reads the manifest, :mod:`~charanim_usd.batch.graph` builds the
task graph, :mod:`~charanim_usd.batch.stamps` keys tasks and records the done ones,
:mod:`~charanim_usd.batch.steps` runs one task, :mod:`~charanim_usd.batch.scheduler` runs the graph and
:mod:`~charanim_usd.batch.summary` reports it.
"""
