"""When an ensemble is stuck where the posterior has no mass, and is started again (DESIGN §6).

Each ensemble starts from its own draw of the overdispersed start distribution
(:func:`~bayesbrdf.inference.start.ensemble_starts`), so that nested R-hat can tell when the
ensembles have not mixed. A start can land in the basin of a local mode that holds a negligible
share of the posterior's mass; the ensemble's walkers then stay there for any practical run
length, and the run cannot converge however long it is. On nbrdf:chrome (default settings, its
batch seed 3802030237) the MAP search ended 500 nats of log posterior below the best mode, and
the four ensembles climbed from it into four local modes, at −24084, −24016, −23926 and −23663,
where they stayed from step 1600 to 2300 (each within 0.3 nats); the log posterior on the line
between the lowest and the highest falls to −24574 between them. With restarts (ensemble 0 at
step 900, then 1 and 3 at 1400 and 2 at 1600, each around the best mode known then) all four
reached a mode at −23610 that none had found alone, and the run converged in 2200 steps
(nested R-hat 1.0077, bulk ESS 567; results/nbrdf_convergence.csv).

The rule, checked at every multiple of ``pilot`` on the last ``3 pilot / 4`` steps of each
ensemble (the surrogate's window, :mod:`bayesbrdf.inference.schedule`):

- each ensemble's share of the mass is estimated from a Gaussian approximation of its window's
  draws: over a Gaussian bulk with covariance Σ the mean log posterior is ``log p_max − P/2``,
  so ``log Z ≈ mean(log p) + P/2 + ½ log det(2π Σ)``;
- ensemble ``k`` is *stuck* when its log mass is more than :data:`LOG_MASS_GAP` below that of a
  *reference* ensemble ``j``, and the two are in different places: the 95th percentile of
  ``k``'s log posterior lies below the median of ``j``'s;
- ``j`` must have stopped moving (:func:`stationary`: its window lies inside the box of its
  window a pilot earlier, as a settled surrogate's does) with no restart in either window, and
  neither may be climbing (:func:`bayesbrdf.inference.sampling._climbing`'s rule): an
  ensemble on its way up is not stuck. Whether ``j`` samples with a surrogate does not matter.
  (When it had to, on nbrdf:specular-red-phenolic, whose surrogates all failed their trials,
  three ensembles stayed 30 nats of log posterior below the fourth for 6000 steps.)

A stuck ensemble is *restarted*: its walkers are redrawn from the start distribution
re-centred on the best mode the run has found (the MAP polished from the best draw of the
reference with the most mass: the same overdispersed Laplace draw of a centre and a ball of
walkers around it, from a generator seeded by the run's seed and the step), and its
surrogate's adaptation starts again, at most :data:`MAX_RESTARTS` times per ensemble. The
draws before the last restart are burn-in, as for a change of kernel. A restarted ensemble is
an independent draw of the start distribution around the best mode known, so nested R-hat can
still fail when the ensembles disagree in any other way (slow mixing, modes of comparable mass,
which the gap leaves alone). It cannot show a mode that no ensemble has found.

Within one mode the estimates of two ensembles differ by far less than the gap: their windows
hold 2400 draws each (32 walkers, 75 steps), and the log determinant of a sample covariance of
that many draws in 15 dimensions has an sd well under one nat even when the draws are
correlated over tens of steps; and the percentile rule alone rules out ensembles whose log
posteriors overlap.

Single walkers can be stuck too, where their ensemble is not: a walker in a local mode far from
the others cannot leave it by ensemble moves (a stretch move's proposal lies on the line
through a complementary walker, between it and beyond the stuck one; a differential-evolution
step is as small as the differences of the walkers in the bulk). On
nbrdf:specular-red-phenolic two of 32 walkers stayed 23 nats of log posterior below their
ensemble's median for 6000 steps, so the run could not converge. A walker is a *stray*
(:func:`strays`) when even its highest log posterior over the window lies more than
:func:`stray_gap` below the median of its ensemble's window: over a P-dimensional Gaussian bulk
the log posterior is ``log p_max − χ²_P / 2``, and the gap is the distance from the median of
``χ²_P / 2`` to its ``1 − 10⁻⁴`` quantile (8.5 nats for P = 2, 13.9 for P = 12), which a
walker in the bulk does not stay beyond for a whole window (in the 49 runs of
results/nbrdf_convergence.csv kept on 2026-12-18, no window of a converged run's retained
draws had one, even counting thinned draws). A stray of a calm ensemble is moved onto a draw
of the window's bulk (a draw of a walker that is no stray, with a log posterior above the
window's median), chosen at random (a generator seeded by the run's seed, the ensemble and
the step), at most :data:`MAX_RESTARTS` times per ensemble; like a restart it ends the burn-in
no earlier. (On nbrdf:pink-fabric, with the draws taken from any other walker and a tail of
10⁻⁶, one walker was reset twice onto the draws of seven others that sat with it 17–19 nats
below the median, the cap was reached, and the eight stayed there.)
"""

from collections.abc import Sequence

import numpy as np

from bayesbrdf.inference.schedule import SETTLED_SHARE
from bayesbrdf.inference.surrogate import widened_range

__all__ = [
    "LOG_MASS_GAP",
    "MAX_RESTARTS",
    "STRAY_TAIL",
    "bulk_draws",
    "log_mass",
    "stationary",
    "stray_gap",
    "strays",
    "stuck",
]

#: Nats of estimated log mass below a reference ensemble for an ensemble to be stuck.
LOG_MASS_GAP = 10.0
#: Restarts of one ensemble at most (and, separately, resets of its strays).
MAX_RESTARTS = 2
#: Tail probability of ``χ²_P / 2`` beyond which a walker's best log posterior makes it a stray.
STRAY_TAIL = 1e-4


def log_mass(x: np.ndarray, lp: np.ndarray) -> float:
    """Log mass of the region an ensemble's draws cover, by a Gaussian approximation.

    Parameters
    ----------
    x : numpy.ndarray
        (n, P) draws (walkers and steps pooled).
    lp : numpy.ndarray
        (n,) their log posterior.

    Returns
    -------
    float
        ``mean(lp) + P/2 + ½ log det(2π Σ)``, Σ the sample covariance of ``x``; ``-inf`` when
        Σ is singular or a log posterior is not finite.

    Examples
    --------
    A standard normal in 3 dimensions, normalised, has log mass 0:

    >>> rng = np.random.default_rng(0)
    >>> x = rng.standard_normal((20000, 3))
    >>> lp = -0.5 * (x**2).sum(axis=1) - 1.5 * np.log(2 * np.pi)
    >>> bool(abs(log_mass(x, lp)) < 0.05)
    True
    """
    if not np.all(np.isfinite(lp)):
        return -np.inf
    n_dim = x.shape[1]
    sign, logdet = np.linalg.slogdet(np.atleast_2d(np.cov(x, rowvar=False)))
    if sign <= 0:
        return -np.inf
    return float(np.mean(lp) + 0.5 * n_dim + 0.5 * (n_dim * np.log(2.0 * np.pi) + logdet))


def stationary(previous: np.ndarray, current: np.ndarray) -> bool:
    """Whether an ensemble has stopped moving: its draws stay where they were a pilot earlier.

    The box is a surrogate's (:func:`~bayesbrdf.inference.surrogate.widened_range` of
    ``previous``), and at least
    :data:`~bayesbrdf.inference.schedule.SETTLED_SHARE` of ``current`` must lie in it: the rule
    by which a surrogate settles (:mod:`bayesbrdf.inference.schedule`), on the draws alone.

    Parameters
    ----------
    previous, current : numpy.ndarray
        (n, P) draws of two windows (walkers and steps pooled).

    Returns
    -------
    bool
        False when a draw of ``previous`` is not finite.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> bulk = rng.standard_normal((4000, 3))
    >>> stationary(bulk[:2000], bulk[2000:]), stationary(bulk[:2000], bulk[2000:] + 10.0)
    (True, False)
    """
    if not np.all(np.isfinite(previous)):
        return False
    low, high = widened_range(previous)
    inside = np.all((current >= low) & (current <= high), axis=1)
    return bool(np.mean(inside) >= SETTLED_SHARE)


def stuck(
    x: Sequence[np.ndarray],
    lp: Sequence[np.ndarray],
    *,
    references: Sequence[bool],
    candidates: Sequence[bool],
) -> tuple[list[int], int | None]:
    """The ensembles stuck where another ensemble shows the mass to be negligible.

    Parameters
    ----------
    x, lp : sequence of numpy.ndarray
        Per ensemble, its window's draws (n, P) and their log posterior (n,).
    references : sequence of bool
        Per ensemble, whether it may serve as the reference (:func:`stationary` and not
        climbing).
    candidates : sequence of bool
        Per ensemble, whether it may be restarted (restarts left, its window after its last
        restart, not climbing).

    Returns
    -------
    stuck : list of int
        The stuck ensembles (module docstring), in order.
    reference : int or None
        The reference with the most mass (None when none qualifies).

    Examples
    --------
    Two ensembles in a unit Gaussian and one in a narrow basin 400 nats lower:

    >>> rng = np.random.default_rng(1)
    >>> xs = [rng.standard_normal((2000, 2)) for _ in range(2)] + [
    ...     0.01 * rng.standard_normal((2000, 2))]
    >>> lps = [-0.5 * (v**2).sum(axis=1) for v in xs[:2]] + [
    ...     -400 - 0.5 * ((xs[2] / 0.01) ** 2).sum(axis=1)]
    >>> found, reference = stuck(xs, lps, references=[True] * 3, candidates=[True] * 3)
    >>> found, reference in (0, 1)
    ([2], True)
    """
    mass = [log_mass(xk, lk) for xk, lk in zip(x, lp, strict=True)]
    refs = [j for j, ok in enumerate(references) if ok and np.isfinite(mass[j])]
    out = []
    for k, ok in enumerate(candidates):
        if not ok:
            continue
        high = np.quantile(lp[k], 0.95) if np.all(np.isfinite(lp[k])) else -np.inf
        if any(
            j != k and mass[k] < mass[j] - LOG_MASS_GAP and high < np.median(lp[j]) for j in refs
        ):
            out.append(k)
    return out, max(refs, key=lambda j: mass[j], default=None)


def stray_gap(n_dim: int) -> float:
    """Nats below its ensemble's median log posterior beyond which a walker is a stray.

    The distance from the median of ``χ²_P / 2`` (the drop of the log posterior below its
    maximum over a P-dimensional Gaussian bulk) to its ``1 −`` :data:`STRAY_TAIL` quantile.

    Examples
    --------
    >>> round(stray_gap(2), 1), round(stray_gap(12), 1)
    (8.5, 13.9)
    """
    from scipy.stats import chi2

    return float(0.5 * (chi2.isf(STRAY_TAIL, n_dim) - chi2.median(n_dim)))


def strays(lp: np.ndarray, n_dim: int) -> np.ndarray:
    """The walkers whose best log posterior over a window stays far below their ensemble's.

    Parameters
    ----------
    lp : numpy.ndarray
        (steps, walkers) one ensemble's log posterior over the window.
    n_dim : int
        Parameters sampled.

    Returns
    -------
    numpy.ndarray
        Indices of the walkers whose maximum over the window lies more than
        :func:`stray_gap` below the median of all the window's values (empty when a value is
        not finite).

    Examples
    --------
    Eight walkers in a 2-dimensional Gaussian bulk, the last held 30 nats below it:

    >>> rng = np.random.default_rng(0)
    >>> lp = -0.5 * rng.chisquare(2, size=(75, 8))
    >>> lp[:, 7] -= 30.0
    >>> strays(lp, 2).tolist()
    [7]
    """
    if not np.all(np.isfinite(lp)):
        return np.array([], dtype=int)
    return np.flatnonzero(lp.max(axis=0) < np.median(lp) - stray_gap(n_dim))


def bulk_draws(lp: np.ndarray, lost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (step, walker) indices of a window's draws that a stray may be moved onto.

    The draws of the walkers that are no stray (``lost``) whose log posterior lies above the
    median of the window (``lp``: steps, walkers).
    """
    ok = lp >= np.median(lp)
    ok[:, lost] = False
    return np.nonzero(ok)
