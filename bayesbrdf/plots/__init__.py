"""Figures of the pipeline's results; every function returns its figure, saving is the caller's.

Domain figures (hand-written matplotlib, a :class:`matplotlib.figure.Figure`; ``fig=`` or
``ax=`` draws into one you give): :func:`plot_dettest`, :func:`plot_dettest_prior`,
:func:`plot_prior_curves`, :func:`plot_ppc`, :func:`plot_spheres`, :func:`plot_wavelength`,
:func:`plot_residual_map`, :func:`plot_fits`,
:func:`plot_accuracy_fronts`, :func:`plot_likelihood_bench`, :func:`plot_inclusion_roc`.

Generic posterior plots (arviz-plots, a ``PlotCollection``; ``plot_collection=`` draws into
one), grouped by ensemble where chains are compared (:func:`by_ensemble`): :func:`plot_trace`,
:func:`plot_rank`, :func:`plot_forest`, :func:`plot_rhat`, :func:`plot_ess`,
:func:`plot_marginals`, :func:`plot_pair`.

Save either kind with :func:`save_figure` (atomic), ``fig.savefig`` or ``pc.savefig``.
Importing this package loads neither matplotlib nor arviz: each function imports them.
"""

from bayesbrdf.plots._style import parameter_label, save_figure
from bayesbrdf.plots.bench import plot_accuracy_fronts, plot_inclusion_roc, plot_likelihood_bench
from bayesbrdf.plots.dettest import plot_dettest, plot_dettest_prior, plot_prior_curves
from bayesbrdf.plots.fits import plot_fits
from bayesbrdf.plots.posterior import (
    by_ensemble,
    plot_ess,
    plot_forest,
    plot_marginals,
    plot_pair,
    plot_rank,
    plot_rhat,
    plot_trace,
)
from bayesbrdf.plots.ppc import plot_ppc
from bayesbrdf.plots.spheres import plot_spheres
from bayesbrdf.plots.wavelength import plot_residual_map, plot_wavelength

__all__ = [
    "by_ensemble",
    "parameter_label",
    "plot_accuracy_fronts",
    "plot_dettest",
    "plot_dettest_prior",
    "plot_ess",
    "plot_fits",
    "plot_forest",
    "plot_inclusion_roc",
    "plot_likelihood_bench",
    "plot_marginals",
    "plot_pair",
    "plot_ppc",
    "plot_prior_curves",
    "plot_rank",
    "plot_residual_map",
    "plot_rhat",
    "plot_spheres",
    "plot_trace",
    "plot_wavelength",
    "save_figure",
]
