"""Foundations every stage uses: errors, atomic writes, the BRDF table, the data home.

- :mod:`~bayesbrdf.core.errors`: :class:`~bayesbrdf.core.errors.BadInput`, the one error type
  for bad input;
- :mod:`~bayesbrdf.core.atomic`: write a file so that readers see the old or the new one;
- :mod:`~bayesbrdf.core.table`: :class:`~bayesbrdf.core.table.BRDFTable`, the table every
  source returns;
- :mod:`~bayesbrdf.core.data`: where the shared reference data are found;
- :mod:`~bayesbrdf.core.versions`: the package versions recorded with a result.

Nothing here imports any other part of the package.
"""

__all__ = ["atomic", "data", "errors", "table", "versions"]
