"""Stage 8: many fits at once, resumable, on local processes or a dask cluster.

- :mod:`~bayesbrdf.batch.tasks`: sources expanded into tasks, each task's run and summary
  rows, and :func:`~bayesbrdf.batch.tasks.run_batch`;
- :mod:`~bayesbrdf.batch.executors`: the local process pool and the dask executor.
"""

__all__ = ["executors", "tasks"]
