"""Stage 5: the log posterior of a model given reduced data (DESIGN §6).

:class:`~bayesbrdf.posterior.log_posterior.LogPosterior` adds the likelihood of the data at
a scene's points (:class:`~bayesbrdf.posterior.log_posterior.FitData`), the priors and the
derivative test's dominance term
(:class:`~bayesbrdf.posterior.log_posterior.DominanceTerm`).
"""

from bayesbrdf.posterior.log_posterior import DominanceTerm, FitData, LogPosterior

__all__ = ["DominanceTerm", "FitData", "LogPosterior"]
