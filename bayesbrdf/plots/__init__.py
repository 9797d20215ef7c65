"""Plots of the pipeline's results; each returns its figure, saving is the caller's."""

from bayesbrdf.plots.domain import *  # noqa: F403
from bayesbrdf.plots.domain import __all__  # noqa: F401
