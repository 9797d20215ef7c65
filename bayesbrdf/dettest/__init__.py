"""Stage 3: the derivative test of Holzschuch & Pacanowski (2015), cell by cell (DESIGN §5).

It compares the log-derivatives of a reduced BRDF along the frequency direction with those a
pure microfacet lobe would have, and turns the difference into per-cell prior probabilities of
diffraction dominance. :func:`~bayesbrdf.dettest.derivatives.compute_dettest` is the entry point;
:func:`bayesbrdf.derivative_test` calls it on a source.
"""

from bayesbrdf.dettest.derivatives import DetTest, compute_dettest, n_diffraction_cells

__all__ = ["DetTest", "n_diffraction_cells", "compute_dettest"]
