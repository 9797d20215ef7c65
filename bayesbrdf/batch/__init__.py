"""Stage 8: many fits at once, resumable, on local processes or a dask cluster.

- :mod:`~bayesbrdf.batch.sources`: what a user gives (paths, globs, ``nbrdf:all``, lists)
  expanded into sources;
- :mod:`~bayesbrdf.batch.tasks`: the tasks (source × model, each with its own seed) and the
  work of one task in a worker: its run and summary rows;
- :mod:`~bayesbrdf.batch.runner`: :func:`~bayesbrdf.batch.runner.execute_batch`, which keeps the
  output folder consistent and resumable;
- :mod:`~bayesbrdf.batch.executors`: the local process pool and the dask executor.
"""

__all__ = ["executors", "runner", "sources", "tasks"]
