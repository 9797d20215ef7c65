"""A cheap stand-in for the log posterior near its bulk, fitted to a pilot chain (DESIGN §6).

The surrogate only shapes proposals (:mod:`bayesbrdf.inference.moves`): the sampler still
accepts with the exact posterior, so a poor surrogate costs efficiency, never correctness.

Form. With ``u`` the whitened sampling coordinates (mean and covariance of the pilot draws)
and ``B(u) = [1, u_i, u_i u_j (i <= j)]`` the quadratic basis,

    log p(z) ≈ a · B(u)

is the Laplace-like quadratic. When one coordinate is the log of a noise scale σ0 whose square
adds to a known variance floor ``v`` (``s² = σ0² + s²_noise``, DESIGN §6), a quadratic fits
badly: where σ0 is small against the measurement noise its posterior is flat towards 0 and
steep above. The Gaussian log-likelihood ``-½ Σ r²(θ)/(σ0² + v_i) - ½ Σ log(σ0² + v_i)`` with
one typical ``v`` gives the form used then (``u`` over the other coordinates, ``s = log σ0``):

    log p(z) ≈ a · B(u) + b · B(u) / (e^{2s} + v) + c1 s + c2 log(e^{2s} + v) + c3 e^{2s},

linear in its coefficients, so it is fitted by least squares. On the synthetic
metal-diffraction posterior (12 parameters; all points evaluated in 300 plain steps) the
quadratic leaves an RMS error of 0.8 nats, this form 0.07; refitted from the first transitions
(:mod:`bayesbrdf.inference.sampling`), its error over a fit's kept draws has an sd of
0.001-0.007 nats.

When a pilot has too few distinct draws for this form (it has about twice the quadratic's
coefficients, and a short run with a low acceptance may not reach
:data:`MIN_POINTS_PER_COEF` draws per coefficient), the plain quadratic in all coordinates is
fitted instead: a worse surrogate costs acceptance, not correctness.

Outside a box around the pilot draws (their range, widened by the range on each side, and cut
to the posterior's support when it is given) the surrogate is ``-inf``, so that proposals drawn
from it stay where it was fitted and never leave the support. The cut matters where a
posterior sits against a bound: on ``nbrdf:aluminium`` F0_R and F0_B lie 1-2 sd below 1, and
the boxes reached past 1; cutting them raised the transition acceptance of the same fit (same
seed) from 0.15-0.18 to 0.44-0.49.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["QuadraticSurrogate", "fit_surrogate", "widened_range"]

#: Pilot draws further than this below the best one are left out of the fit (nats).
FIT_WINDOW = 50.0
#: Fewer distinct pilot draws than this many per coefficient: no surrogate.
MIN_POINTS_PER_COEF = 3.0


def widened_range(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box of draws ``z`` (n, P): their range, widened by the range on each side.

    Examples
    --------
    >>> widened_range(np.array([[0.0, 1.0], [1.0, 3.0]]))
    (array([-1., -1.]), array([2., 5.]))
    """
    low, high = z.min(axis=0), z.max(axis=0)
    span = high - low
    return low - span, high + span


@dataclass(frozen=True)
class QuadraticSurrogate:
    """``log p(z)`` approximated as in the module docstring; call it on ``(n, P)`` arrays.

    Attributes
    ----------
    mean : numpy.ndarray
        (P,) pilot mean, in sampling coordinates.
    whiten : numpy.ndarray
        (Q, Q) inverse Cholesky factor of the pilot covariance of the quadratic coordinates
        (all but ``noise_column``).
    quad : numpy.ndarray
        (2, Q + 1, Q + 1) the two quadratic forms (``a`` and ``b``) on ``[1, u]``, symmetric.
    extra : numpy.ndarray
        (3,) ``c1, c2, c3``; zeros without a noise column.
    noise_column : int
        Column of ``log σ0``, or -1.
    floor : float
        The variance floor ``v``.
    low, high : numpy.ndarray
        (P,) the box outside which the surrogate is ``-inf``.
    rms : float
        RMS error over the fitted draws (nats).
    n_points : int
        Distinct draws fitted.
    """

    mean: np.ndarray
    whiten: np.ndarray
    quad: np.ndarray
    extra: np.ndarray
    noise_column: int
    floor: float
    low: np.ndarray
    high: np.ndarray
    rms: float
    n_points: int

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """The surrogate at ``z`` (n, P): (n,), ``-inf`` outside the box."""
        z = np.asarray(z, dtype=float)
        inside = self._inside(z)
        cols = self._quadratic_columns(z.shape[1])
        u1 = np.empty((z.shape[0], len(cols) + 1))
        u1[:, 0] = 1.0
        u1[:, 1:] = (z[:, cols] - self.mean[cols]) @ self.whiten.T
        value = np.sum((u1 @ self.quad[0]) * u1, axis=1)
        if self.noise_column >= 0:
            s = z[:, self.noise_column]
            e2s = np.exp(2.0 * s)
            v = e2s + self.floor
            value += np.sum((u1 @ self.quad[1]) * u1, axis=1) / v
            value += self.extra[0] * s + self.extra[1] * np.log(v) + self.extra[2] * e2s
        return np.where(inside, value, -np.inf)

    def share_inside(self, z: np.ndarray) -> float:
        """The share of the rows of ``z`` (n, P) inside the box where the surrogate is finite."""
        return float(np.mean(self._inside(np.asarray(z, dtype=float))))

    def _inside(self, z: np.ndarray) -> np.ndarray:
        """(n,) bool: which rows of ``z`` lie in the box."""
        return np.all((z >= self.low) & (z <= self.high), axis=1)

    def _quadratic_columns(self, n_dim: int) -> list[int]:
        return [i for i in range(n_dim) if i != self.noise_column]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (for HDF5 attributes); :meth:`from_arrays` inverts it."""
        return {
            "mean": self.mean,
            "whiten": self.whiten,
            "quad": self.quad,
            "extra": self.extra,
            "scalars": np.array([self.noise_column, self.floor, self.rms, self.n_points]),
            "low": self.low,
            "high": self.high,
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "QuadraticSurrogate":
        """The surrogate :meth:`to_arrays` gave."""
        noise_column, floor, rms, n_points = (float(v) for v in a["scalars"])
        return cls(
            mean=np.asarray(a["mean"], dtype=float),
            whiten=np.asarray(a["whiten"], dtype=float),
            quad=np.asarray(a["quad"], dtype=float),
            extra=np.asarray(a["extra"], dtype=float),
            noise_column=int(noise_column),
            floor=floor,
            low=np.asarray(a["low"], dtype=float),
            high=np.asarray(a["high"], dtype=float),
            rms=rms,
            n_points=int(n_points),
        )


def fit_surrogate(
    z: np.ndarray,
    lp: np.ndarray,
    *,
    noise_column: int | None = None,
    floor: float = 0.0,
    bounds: np.ndarray | None = None,
) -> QuadraticSurrogate | None:
    """Fit the surrogate to pilot draws ``z`` (n, P) with log posterior ``lp`` (n,).

    Parameters
    ----------
    z : numpy.ndarray
        Draws in sampling coordinates (repeats, as from rejected steps, are dropped).
    lp : numpy.ndarray
        Their log posterior.
    noise_column : int, optional
        Column of ``log σ0`` (module docstring); None for the plain quadratic.
    floor : float
        The variance floor ``v`` (> 0) that goes with ``noise_column``.
    bounds : numpy.ndarray, optional
        (P, 2) the support in sampling coordinates (may be infinite): the box is cut to it.

    Returns
    -------
    QuadraticSurrogate or None
        With ``noise_column``, the plain quadratic (``noise_column == -1``) when there are too
        few draws for the noise form (module docstring). None when there are too few distinct
        finite draws even for the quadratic (:data:`MIN_POINTS_PER_COEF` per coefficient) or
        their covariance is singular.
    """
    z = np.asarray(z, dtype=float)
    lp = np.asarray(lp, dtype=float)
    ok = np.isfinite(lp) & np.all(np.isfinite(z), axis=1)
    z, lp = z[ok], lp[ok]
    if z.shape[0] == 0:
        return None
    z, first = np.unique(z, axis=0, return_index=True)
    lp = lp[first]
    keep = lp > lp.max() - FIT_WINDOW
    z, lp = z[keep], lp[keep]
    n, n_dim = z.shape
    col = -1 if noise_column is None else int(noise_column)
    if col >= 0 and n < MIN_POINTS_PER_COEF * _n_coefficients(n_dim, col):
        col = -1
    if n < MIN_POINTS_PER_COEF * _n_coefficients(n_dim, col):
        return None
    cols = [i for i in range(n_dim) if i != col]
    q = len(cols)
    n_basis = 1 + q + q * (q + 1) // 2
    mean = z.mean(axis=0)
    try:
        whiten = np.linalg.inv(np.linalg.cholesky(np.cov(z[:, cols].T).reshape(q, q)))
    except np.linalg.LinAlgError:
        return None
    u = (z[:, cols] - mean[cols]) @ whiten.T
    iu, ju = np.triu_indices(q)
    basis = np.hstack([np.ones((n, 1)), u, u[:, iu] * u[:, ju]])
    if col >= 0:
        s = z[:, col]
        v = np.exp(2.0 * s) + floor
        design = np.hstack([basis, basis / v[:, None], np.column_stack([s, np.log(v), v - floor])])
    else:
        design = basis
    coef, *_ = np.linalg.lstsq(design, lp, rcond=None)
    rms = float(np.sqrt(np.mean((design @ coef - lp) ** 2)))
    quad = np.stack([_form(coef[:n_basis], q), _form(coef[n_basis : 2 * n_basis], q)])
    extra = coef[2 * n_basis :] if col >= 0 else np.zeros(3)
    low, high = widened_range(z)
    if bounds is not None:
        low = np.maximum(low, np.asarray(bounds, dtype=float)[:, 0])
        high = np.minimum(high, np.asarray(bounds, dtype=float)[:, 1])
    return QuadraticSurrogate(
        mean=mean,
        whiten=whiten,
        quad=quad,
        extra=np.asarray(extra, dtype=float),
        noise_column=col,
        floor=float(floor) if col >= 0 else 0.0,
        low=low,
        high=high,
        rms=rms,
        n_points=n,
    )


def _n_coefficients(n_dim: int, noise_column: int) -> int:
    """Coefficients in ``n_dim`` coordinates (the noise form if ``noise_column >= 0``)."""
    q = n_dim - (noise_column >= 0)
    n_basis = 1 + q + q * (q + 1) // 2
    return 2 * n_basis + 3 if noise_column >= 0 else n_basis


def _form(c: np.ndarray, q: int) -> np.ndarray:
    """The symmetric (q + 1, q + 1) matrix M with ``[1, u] M [1, u] = c · [1, u, u_i u_j]``."""
    m = np.zeros((q + 1, q + 1))
    if c.size == 0:
        return m
    m[0, 0] = c[0]
    m[0, 1:] = m[1:, 0] = 0.5 * c[1 : q + 1]
    iu, ju = np.triu_indices(q)
    quad = np.zeros((q, q))
    quad[iu, ju] = c[q + 1 :]
    m[1:, 1:] = 0.5 * (quad + quad.T)
    return m
