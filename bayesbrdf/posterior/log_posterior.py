"""The log posterior of a fit: priors + likelihood of the reduced data + dominance prior (§6).

Data per valid cell and channel: ``y = log(ρ̄ + ε)`` with measurement-noise variance
``s_noise²`` from the mirror bins (:class:`~bayesbrdf.reduction.Reduced`). The model's prediction
``m(θ) = log(mean of the model over the same φd bins + ε)`` comes from a compiled
:class:`~bayesbrdf.evaluation.plan.Plan`. Likelihoods (:data:`LIKELIHOODS`):

- ``normal``: Normal(y; m, s), ``s² = σ0² + s_noise²`` (the default; fused in the plan);
- ``student-t``: Student-t(ν) with the same scale, for robustness;
- ``mixture``: each cell explained by one lobe, ``π Normal(y; log(ρd + ρ_diff + ε), s) +
  (1 − π) Normal(y; log(ρd + ρ_CT + ε), s)`` with π the derivative test's prior.

The dominance prior ``β Σ log(π_i q_i(θ) + (1 − π_i)(1 − q_i(θ)))`` feeds the derivative
test's per-cell priors π_i into the posterior; ``q_i(θ)`` is the same likelihood ratio
evaluated at the model's own noiseless N (the data's stencil, masks, N_S and σ), so that π and
q answer one question on one scale. π comes from the same data, so the term uses the data
twice; it is kept out of the pointwise log-likelihood that LOO sees.
"""

from dataclasses import dataclass
from typing import cast

import numpy as np

from bayesbrdf.core.errors import BadInput
from bayesbrdf.dettest.derivatives import DetTest
from bayesbrdf.dettest.priors import ratio_prior
from bayesbrdf.evaluation.plan import Plan, ReducedScene
from bayesbrdf.inference.priors import PriorSet
from bayesbrdf.reduction import Reduced

__all__ = ["LIKELIHOODS", "DominanceTerm", "FitData", "LogPosterior"]

LIKELIHOODS = ("normal", "student-t", "mixture")
_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True, eq=False)
class FitData:
    """The reduced data at a scene's points.

    Attributes
    ----------
    y : numpy.ndarray
        (n, 3) ``log(ρ̄ + ε)``.
    s2_noise : numpy.ndarray
        (n, 3) measurement-noise variance of ``y``.
    mask : numpy.ndarray
        (n, 3) bool, which (point, channel) pairs enter the likelihood.
    """

    y: np.ndarray
    s2_noise: np.ndarray
    mask: np.ndarray

    @classmethod
    def from_scene(cls, reduced: Reduced, scene: ReducedScene) -> "FitData":
        """Gather ``y``, ``sigma_y²`` and the validity of the scene's cells."""
        ih, id_ = scene.cells[:, 0], scene.cells[:, 1]
        mask = reduced.valid[ih, id_] & scene.channel_mask
        return cls(
            y=np.where(mask, reduced.y[ih, id_], 0.0),
            s2_noise=np.where(mask, reduced.sigma_y[ih, id_] ** 2, 0.0),
            mask=mask,
        )

    @property
    def n_obs(self) -> int:
        """Number of (point, channel) observations."""
        return int(self.mask.sum())


class DominanceTerm:
    """``Σ log(π q(θ) + (1 − π)(1 − q(θ)))`` over the derivative test's valid cells.

    The data's finite-difference stencil is turned once into two sparse matrices that map the
    plan's ``log(ρ̄ + ε)`` (walkers x points·channels) straight to the gradient at the valid
    (cell, channel) pairs, so a call costs two sparse products and a few passes over those
    pairs rather than passes over the whole 90 x 90 x 3 grid.

    Parameters
    ----------
    dettest : DetTest
        The data's derivative test (π, N_S, σ, stencil).
    scene : ReducedScene
        The scene whose points the plan predicts.
    eps : float
        The ε of ``y``.
    """

    def __init__(self, dettest: DetTest, scene: ReducedScene, *, eps: float):
        from scipy import sparse

        st = dettest.stencil
        n_points = len(scene.cells)
        column = np.full(st.valid.shape, -1)
        ch = np.arange(3)
        column[scene.cells[:, 0], scene.cells[:, 1]] = np.where(
            scene.channel_mask, np.arange(n_points)[:, None] * 3 + ch, -1
        )
        self.valid = st.valid & (column >= 0)
        ih, id_, ic = np.nonzero(self.valid)
        n = ih.size
        offsets = np.arange(st.w_h.shape[0]) - st.w_h.shape[0] // 2
        mats = []
        for w, axis in ((st.w_h, 0), (st.w_d, 1)):
            rows, cols, vals = [], [], []
            for j, k in enumerate(offsets):
                wk = w[j][ih, id_, ic]
                use = wk != 0.0
                nh, nd = ih + k * (axis == 0), id_ + k * (axis == 1)
                col = column[np.clip(nh, 0, 89)[use], np.clip(nd, 0, 89)[use], ic[use]]
                if (col < 0).any():
                    raise ValueError("the derivative-test stencil reads cells the scene lacks")
                rows.append(np.nonzero(use)[0])
                cols.append(col)
                vals.append(wk[use])
            mats.append(
                sparse.csr_matrix(
                    (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                    shape=(n, 3 * n_points),
                )
            )
        self._d_h, self._d_d = mats
        th, td = st.theta_h[ih], st.theta_d[id_]
        self._t_h, self._t_d = np.sin(th) * np.sin(td), np.cos(th) * np.cos(td)
        self._t_norm = np.hypot(self._t_h, self._t_d)
        self.prior = dettest.prior[self.valid]
        self.N_S = dettest.N_S[self.valid]
        self.sigma = dettest.sigma[self.valid]
        self.pi_min = dettest.pi_min
        self.eps = eps

    @property
    def n_cells(self) -> int:
        """Number of (cell, channel) pairs in the term."""
        return int(self.prior.size)

    def _model_N(self, rho: np.ndarray) -> np.ndarray:
        """The model's N at the valid pairs, ``(n_cells, W)`` (contiguous, for speed)."""
        log_rho = np.log(rho.reshape(rho.shape[0], -1).T + self.eps)
        g_h = self._d_h @ log_rho
        g_d = self._d_d @ log_rho
        den = np.sqrt(g_h * g_h + g_d * g_d)
        den *= self._t_norm[:, None]
        num = g_h * self._t_h[:, None]
        num += g_d * self._t_d[:, None]
        n = np.divide(num, den, out=np.zeros_like(num), where=den > 0.0)
        return np.clip(n, -1.0, 1.0, out=n)

    def _log_agreement(self, rho: np.ndarray) -> np.ndarray:
        q = ratio_prior(
            self._model_N(rho), self.N_S[:, None], self.sigma[:, None], pi_min=self.pi_min
        )
        p = self.prior[:, None]
        return np.log(p * q + (1.0 - p) * (1.0 - q))

    def model_prior(self, rho: np.ndarray) -> np.ndarray:
        """q(θ) per walker at the valid pairs, ``(W, n_cells)``, from ``rho`` (W, n_points, 3)."""
        n = self._model_N(rho)
        return ratio_prior(n, self.N_S[:, None], self.sigma[:, None], pi_min=self.pi_min).T

    def __call__(self, rho: np.ndarray) -> np.ndarray:
        """The term per walker, ``(W,)`` (a fused compiled kernel; equals the numpy form)."""
        log_rho_t = np.ascontiguousarray(np.log(rho.reshape(rho.shape[0], -1) + self.eps).T)
        return self.from_log_rho(log_rho_t)

    def from_log_rho(self, log_rho_t: np.ndarray) -> np.ndarray:
        """The term per walker from ``log(ρ̄ + ε)`` laid out (points · channels, W), C order."""
        from bayesbrdf.evaluation.dominance_kernel import dominance_sum

        dh, dd = self._d_h, self._d_d
        return dominance_sum(
            np.ascontiguousarray(log_rho_t),
            dh.indptr, dh.indices, dh.data,
            dd.indptr, dd.indices, dd.data,
            self._t_h, self._t_d, self._t_norm,
            self.prior, self.N_S, 1.0 / (2.0 * np.maximum(self.sigma, 1e-12) ** 2),
            self.pi_min,
        )  # fmt: skip

    def reference(self, rho: np.ndarray) -> np.ndarray:
        """The term per walker in plain numpy (the oracle of the compiled kernel)."""
        return self._log_agreement(rho).sum(axis=0)


class LogPosterior:
    """Vectorised log posterior in sampler coordinates: ``(W, P) -> (W,)``.

    The parameter columns are the plan's physical parameters followed by ``sigma0``.

    Parameters
    ----------
    plan : Plan
        The compiled model on a reduced scene.
    priors : PriorSet
        Priors over ``plan.parameter_names + ("sigma0",)``.
    data : FitData
        Observations at the scene's points.
    likelihood : str
        One of :data:`LIKELIHOODS`.
    nu : float
        Degrees of freedom of the Student-t likelihood.
    dominance : DominanceTerm or None
        The dominance prior; None or ``beta = 0`` turns it off.
    beta : float
        Weight of the dominance prior.
    mixture_prior : numpy.ndarray or None
        (n, 3) π per point for ``likelihood="mixture"``.
    """

    def __init__(
        self,
        plan: Plan,
        priors: PriorSet,
        data: FitData,
        *,
        likelihood: str = "normal",
        nu: float = 4.0,
        dominance: DominanceTerm | None = None,
        beta: float = 1.0,
        mixture_prior: np.ndarray | None = None,
    ):
        if likelihood not in LIKELIHOODS:
            raise BadInput(f"unknown likelihood {likelihood!r}; valid: {', '.join(LIKELIHOODS)}")
        expected = (*plan.parameter_names, "sigma0")
        if tuple(priors.names) != expected:
            raise ValueError(f"priors must cover {expected}, got {tuple(priors.names)}")
        if likelihood == "mixture":
            if plan.spec.specular is None or plan.spec.diffraction is None:
                raise BadInput("likelihood='mixture' needs a specular and a diffraction lobe")
            if mixture_prior is None:
                raise ValueError("the mixture likelihood needs the per-point prior")
        self.plan, self.priors, self.data = plan, priors, data
        self.likelihood, self.nu = likelihood, float(nu)
        self.dominance = dominance if (dominance is not None and beta > 0.0) else None
        self.beta = float(beta)
        self.mixture_prior = mixture_prior
        self.names = expected
        self.n_physical = len(plan.parameter_names)
        self._gaussian = plan.gaussian(data.y, data.s2_noise, data.mask)

    def natural(self, z: np.ndarray) -> np.ndarray:
        """Natural-unit parameters from sampler coordinates."""
        return self.priors.from_unconstrained(z)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Log posterior per walker; −inf outside the support."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        out = self.priors.log_prior(z)
        ok = np.isfinite(out)
        if ok.any():
            out[ok] += self._log_likelihood_and_dominance(self.natural(z[ok]))
        return out

    def _split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.ascontiguousarray(x[:, : self.n_physical]), x[:, self.n_physical]

    def _log_likelihood_and_dominance(self, x: np.ndarray) -> np.ndarray:
        if self.dominance is None or self.likelihood == "mixture":
            dom = 0.0 if self.dominance is None else self._dominance(x)
            return self.log_likelihood(x) + dom
        theta, sigma0 = self._split(x)
        if self.likelihood == "normal":  # one fused evaluation gives both terms' inputs
            ll, log_rho_t = self._gaussian.loglike_and_log_rho(theta, sigma0)
            return ll + self.beta * self.dominance.from_log_rho(log_rho_t)
        rho = self.plan.evaluate(theta)
        ll = np.sum(self._pointwise_from_rho(rho, sigma0), axis=(1, 2))
        return ll + self.beta * self.dominance(rho)

    def log_likelihood(self, x: np.ndarray) -> np.ndarray:
        """Log-likelihood per walker, natural-unit ``x`` of shape ``(W, P)``."""
        if self.likelihood == "normal":
            return self._gaussian.loglike(*self._split(x))
        return np.sum(self.pointwise(x), axis=(1, 2))

    def pointwise(self, x: np.ndarray) -> np.ndarray:
        """Pointwise log-likelihood ``(W, n_points, 3)``, 0 where masked (for LOO)."""
        theta, sigma0 = self._split(x)
        d = self.data
        if self.likelihood == "normal":
            return self._gaussian.pointwise(theta, sigma0)
        if self.likelihood == "student-t":
            return self._pointwise_from_rho(self.plan.evaluate(theta), sigma0)
        s2 = sigma0[:, None, None] ** 2 + d.s2_noise[None]
        eps = self.plan.eps
        comp = self.plan.evaluate_components(theta)
        base = comp.get("lambert", 0.0)
        ll_d = _normal(d.y, np.log(base + comp["diffraction"] + eps), s2)
        ll_s = _normal(d.y, np.log(base + comp["specular"] + eps), s2)
        pi = cast(np.ndarray, self.mixture_prior)[None]  # set for the mixture likelihood
        ll = np.logaddexp(np.log(pi) + ll_d, np.log1p(-pi) + ll_s)
        return np.where(d.mask, ll, 0.0)

    def _pointwise_from_rho(self, rho: np.ndarray, sigma0: np.ndarray) -> np.ndarray:
        """Normal or Student-t pointwise log-likelihood of a model prediction ``rho``."""
        d = self.data
        s2 = sigma0[:, None, None] ** 2 + d.s2_noise[None]
        r = d.y - np.log(rho + self.plan.eps)
        if self.likelihood == "normal":
            ll = -0.5 * (r * r / s2 + np.log(s2) + _LOG_2PI)
        else:
            from scipy.special import gammaln

            nu = self.nu
            const = gammaln(0.5 * (nu + 1)) - gammaln(0.5 * nu) - 0.5 * np.log(nu * np.pi)
            ll = const - 0.5 * np.log(s2) - 0.5 * (nu + 1) * np.log1p(r * r / (nu * s2))
        return np.where(d.mask, ll, 0.0)

    def _dominance(self, x: np.ndarray) -> np.ndarray:
        theta, _ = self._split(x)
        dominance = cast(DominanceTerm, self.dominance)  # only called with a dominance term
        return self.beta * dominance(self.plan.evaluate(theta))

    def responsibilities(self, x: np.ndarray) -> np.ndarray:
        """Posterior probability that diffraction explains each point (mixture likelihood)."""
        theta, sigma0 = self._split(x)
        d = self.data
        s2 = sigma0[:, None, None] ** 2 + d.s2_noise[None]
        comp = self.plan.evaluate_components(theta)
        base = comp.get("lambert", 0.0)
        eps = self.plan.eps
        pi = cast(np.ndarray, self.mixture_prior)  # set for the mixture likelihood
        a = np.log(pi) + _normal(d.y, np.log(base + comp["diffraction"] + eps), s2)
        b = np.log1p(-pi) + _normal(d.y, np.log(base + comp["specular"] + eps), s2)
        return np.where(d.mask, np.exp(a - np.logaddexp(a, b)), 0.0)


def _normal(y: np.ndarray, m: np.ndarray, s2: np.ndarray) -> np.ndarray:
    r = y - m
    return -0.5 * (r * r / s2 + np.log(s2) + _LOG_2PI)
