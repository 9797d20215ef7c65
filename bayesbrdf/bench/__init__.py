"""Benchmarks behind ``bayesbrdf bench`` (docs/performance.md).

- :mod:`~bayesbrdf.bench.likelihood`: the likelihood's cost per point and thread;
- :mod:`~bayesbrdf.bench.exact`: the exact (slow) reference evaluation used as the oracle;
- :mod:`~bayesbrdf.bench.accuracy`: what each accuracy setting costs in time;
- :mod:`~bayesbrdf.bench.peers`: effective samples per second against lmfit + emcee.
"""

__all__ = ["accuracy", "exact", "likelihood", "peers"]
