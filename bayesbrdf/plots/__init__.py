"""Plots of the pipeline's results; each returns its figure, saving is the caller's."""

from bayesbrdf.plots.dettest import *  # noqa: F403
from bayesbrdf.plots.dettest import __all__  # noqa: F401
