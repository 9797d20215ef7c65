"""Stage 4: evaluating a model where the data are (DESIGN §4).

- :mod:`~bayesbrdf.evaluation.plan`: scenes (reduced cells, raw directions) and the compiled
  plan that evaluates a model on them for a batch of parameter vectors;
- :mod:`~bayesbrdf.evaluation.kernels`: its numba kernel;
- :mod:`~bayesbrdf.evaluation.dominance_kernel`: the numba kernel of the dominance prior;
- :mod:`~bayesbrdf.evaluation.render`: spheres lit by point lights, measured beside fitted.

Importing this package needs numpy only; numba is imported when the first plan is compiled.
"""

__all__ = ["dominance_kernel", "kernels", "plan", "render"]
