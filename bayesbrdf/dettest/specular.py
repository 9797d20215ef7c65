"""The specular reference N_S of the derivative test: the N of a specular-only explanation.

A GGX lobe over a roughness grid plus an f-only term, fitted by non-negative least squares to
the reduced data (:func:`fit_specular`); :func:`specular_reference` is its N on the stencil
(DESIGN §5).
"""

import functools
from dataclasses import dataclass, field

import numpy as np

from bayesbrdf.core.table import CHANNELS
from bayesbrdf.dettest.stencil import Stencil
from bayesbrdf.reduction import Reduced

__all__ = ["SPECULAR_ALPHAS", "SpecularFit", "fit_specular", "specular_reference"]

#: Roughness grid of the reference fit behind N_S (log-spaced over the prior range 1e-4 to 1).
SPECULAR_ALPHAS = tuple(float(a) for a in np.geomspace(1e-4, 1.0, 20))


def _ggx_phi_mean(theta_h, theta_d, phi_d, bins, alphas) -> np.ndarray:
    """φd mean over ``bins`` of ``D G / (4 cos θi cos θo)`` for each α; shape (n_α, ...).

    ``theta_h``, ``theta_d``: (...,); ``phi_d``: (n_φ,); ``bins``: (..., n_φ) bool. Cells
    without a bin above the horizon get 0. G is the height-correlated Smith term of GGX,
    ``1 / (1 + Λ(θi) + Λ(θo))`` with ``Λ = (sqrt(1 + α² tan²θ) − 1) / 2``, written out here
    so that tan²θ and the cosines are computed once for the whole α grid (the test checks it
    against :mod:`bayesbrdf.physics.ndf`).
    """
    # Imported here: physics.ndf loads scipy.special, which `bayesbrdf --help` should not pay.
    from bayesbrdf.physics.ndf import ggx_d

    th = np.asarray(theta_h, dtype=float)
    td = np.asarray(theta_d, dtype=float)[..., None]
    a = np.cos(th)[..., None] * np.cos(td)
    b = np.sin(th)[..., None] * np.sin(td) * np.cos(phi_d)
    cos_i, cos_o = a - b, a + b
    ok = bins & (cos_i > 0.0) & (cos_o > 0.0)
    cos_i, cos_o = np.where(ok, cos_i, 1.0), np.where(ok, cos_o, 1.0)
    tan2_i, tan2_o = 1.0 / cos_i**2 - 1.0, 1.0 / cos_o**2 - 1.0
    weight = np.where(ok, 0.25 / (cos_i * cos_o), 0.0) / np.maximum(ok.sum(-1), 1)[..., None]
    out = np.empty((len(alphas), *ok.shape[:-1]))
    for k, alpha in enumerate(alphas):
        a2 = alpha * alpha
        g = 2.0 / (np.sqrt(1.0 + a2 * tan2_i) + np.sqrt(1.0 + a2 * tan2_o))
        out[k] = ggx_d(np.cos(th), alpha) * np.einsum("...k,...k->...", g, weight)
    return out


@functools.lru_cache(maxsize=4)
def _ggx_log_shape_cached(key: tuple) -> np.ndarray:
    theta_h, theta_d, phi_d, alphas = (np.frombuffer(k) for k in key)
    th, td = np.meshgrid(theta_h, theta_d, indexing="ij")
    bins = np.ones((*th.shape, phi_d.size), dtype=bool)
    mean = _ggx_phi_mean(th, td, phi_d, bins, tuple(alphas))
    shape = np.log(np.maximum(mean, 1e-300))
    shape.setflags(write=False)
    return shape


def _ggx_log_shape(theta_h, theta_d, phi_d, alphas) -> np.ndarray:
    """The log of the GGX φd mean over all above-horizon bins, (n_α, 90, 90); cached in memory."""
    key = tuple(
        np.ascontiguousarray(a, dtype=float).tobytes() for a in (theta_h, theta_d, phi_d, alphas)
    )
    return _ggx_log_shape_cached(key)


def _ggx_log_means(
    reduced: Reduced, alphas: tuple[float, ...], cells: np.ndarray, *, cached: bool
) -> np.ndarray:
    """Log of the GGX φd mean over each cell's valid bins, (n_α, 90, 90, 3).

    Only ``cells`` ((90, 90, 3) bool) are filled (the rest hold 0). The means over all
    above-horizon bins come from the in-memory cache (``cached``) or are computed for these
    cells; cells whose valid bins differ from the above-horizon ones (missing measurements)
    are recomputed over their own bins.
    """
    above = _horizon(reduced.theta_h, reduced.theta_d, reduced.phi_d)
    if cached:
        base = _ggx_log_shape(reduced.theta_h, reduced.theta_d, reduced.phi_d, alphas)
    else:
        base = np.zeros((len(alphas), reduced.theta_h.size, reduced.theta_d.size))
        ih, jd = np.nonzero(cells.any(axis=-1))
        mean = _ggx_phi_mean(
            reduced.theta_h[ih], reduced.theta_d[jd], reduced.phi_d, above[ih, jd], alphas
        )
        base[:, ih, jd] = _log(mean)
    log_m = np.repeat(base[..., None], len(CHANNELS), axis=-1)
    ih, jd, ch = np.nonzero(cells)
    differs = (reduced.bins[ih, jd, :, ch] != above[ih, jd]).any(axis=-1)
    ih, jd, ch = ih[differs], jd[differs], ch[differs]
    if ih.size:
        bins = reduced.bins[ih, jd, :, ch]
        mean = _ggx_phi_mean(reduced.theta_h[ih], reduced.theta_d[jd], reduced.phi_d, bins, alphas)
        log_m[:, ih, jd, ch] = _log(mean)
    return np.where(cells, log_m, 0.0)


def _log(x: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(x, 1e-300))


#: Shapes of the f-only term of the reference fit: β = b/λ (so β x = b f) and the PSD exponent.
F_LOBE_BETAS = tuple(float(b) for b in np.geomspace(0.5, 1000.0, 12))
F_LOBE_EXPONENTS = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 9.0)


@dataclass(frozen=True, eq=False)
class SpecularFit:
    """The fit behind N_S: Lambert + GGX with Schlick Fresnel, plus an f-only term.

    Per channel, least squares in relative error ``(mean − fit) / (mean + eps)`` over the
    test's usable cells::

        mean ≈ lambert + ks M_α(θh, θd) (F0 + (1 − F0) w) + A (1 + β² x²)^(−(c+1)/2)

    with ``w = (1 − cos θd)⁵``, ``x = 2 sin θh cos θd`` and ``M_α`` the φd mean of
    ``D G / (4 cos θi cos θo)`` (GGX, height-correlated Smith) over the cell's valid bins.
    α is shared by the channels; each channel has its own linear, non-negative ``lambert``,
    ``ks F0``, ``ks (1 − F0)`` and ``A`` (so 0 ≤ F0 ≤ 1) and its own shape (β, c) of the
    f-only term, chosen on a grid. The f-only term is the 2015 diffraction lobe with β = b/λ
    free per channel: it takes the diffraction-shaped part of the data, so that the GGX lobe
    is not stretched to imitate it (a specular-only fit of a material with a strong
    diffraction lobe would fit α to the diffraction lobe and give an N_S close to the
    diffraction lobe's own N). No wavelength is assumed.

    Attributes
    ----------
    alpha : float
        The roughness.
    lambert, ks, F0 : numpy.ndarray
        (3,) per channel: ``lambert`` = kd/π in 1/sr, the lobe's scale, Schlick's F0 (1 where
        a channel got no specular lobe).
    f_amplitude, f_beta, f_exponent : numpy.ndarray
        (3,) per channel: A (1/sr), β and c of the f-only term (A = 0: none).
    rms : numpy.ndarray
        (3,) relative rms residual per channel (0 for a channel without cells).
    log_lobe : numpy.ndarray
        (90, 90, 3) log of the specular lobe's shape ``M_α (F0 + (1 − F0) w)`` without its
        scale; what N_S differentiates.
    """

    alpha: float
    lambert: np.ndarray
    ks: np.ndarray
    F0: np.ndarray
    f_amplitude: np.ndarray
    f_beta: np.ndarray
    f_exponent: np.ndarray
    rms: np.ndarray
    log_lobe: np.ndarray = field(repr=False)

    def to_json(self) -> dict:
        """α, and per channel (keyed R, G, B) the fitted coefficients and residual."""
        per = {
            "lambert": self.lambert,
            "ks": self.ks,
            "F0": self.F0,
            "f_amplitude": self.f_amplitude,
            "f_beta": self.f_beta,
            "f_exponent": self.f_exponent,
            "rms": self.rms,
        }
        out: dict = {"alpha": float(self.alpha)}
        for key, values in per.items():
            out[key] = {ch: float(v) for ch, v in zip(CHANNELS, values, strict=True)}
        return out


def _nonneg_lstsq(gram: np.ndarray, rhs: np.ndarray, c0: np.ndarray | float):
    """Batched ``min c0 − 2 c·rhs + c·gram·c`` over ``c ≥ 0``, by every active set.

    ``gram`` (..., k, k), ``rhs`` (..., k), ``c0`` (...); k is small (4). The problem is
    convex, so the best feasible solution over all supports is the optimum. Returns the
    costs (...) and coefficients (..., k).
    """
    k = rhs.shape[-1]
    best_cost = np.broadcast_to(c0, rhs.shape[:-1]).astype(float)
    best = np.zeros(rhs.shape)
    # A relative ridge keeps nearly collinear columns (a flat f-only shape) solvable.
    ridge = 1e-10 * np.trace(gram, axis1=-2, axis2=-1)[..., None, None] + 1e-300
    for subset in range(1, 2**k):
        idx = [j for j in range(k) if subset >> j & 1]
        sub = gram[..., idx, :][..., :, idx] + ridge * np.eye(len(idx))
        coef_s = np.linalg.solve(sub, rhs[..., idx, None])[..., 0]
        coef = np.zeros(rhs.shape)
        coef[..., idx] = coef_s
        cost = c0 - 2.0 * np.einsum("...k,...k->...", coef, rhs)
        cost += np.einsum("...k,...kl,...l->...", coef, gram, coef)
        better = (coef_s >= 0.0).all(axis=-1) & (cost < best_cost)
        best_cost = np.where(better, cost, best_cost)
        best = np.where(better[..., None], coef, best)
    return np.maximum(best_cost, 0.0), best


def _schlick_weight(theta_d: np.ndarray) -> np.ndarray:
    """``w = (1 − cos θd)⁵`` as (1, 90, 1): Schlick's ``F = F0 (1 − w) + w``."""
    return ((1.0 - np.cos(theta_d)) ** 5)[None, :, None]


def _f_lobe_shapes(reduced: Reduced) -> tuple[np.ndarray, np.ndarray]:
    """The f-only shapes (K, 90, 90) on the grid of (β, c), and their (β, c) as (K, 2)."""
    x = 2.0 * np.sin(reduced.theta_h)[:, None] * np.cos(reduced.theta_d)[None, :]
    params = np.array([(b, c) for b in F_LOBE_BETAS for c in F_LOBE_EXPONENTS])
    beta, expo = params[:, 0, None, None], params[:, 1, None, None]
    return (1.0 + (beta * x) ** 2) ** (-(expo + 1.0) / 2.0), params


def _fit_coefficients(
    reduced: Reduced, cells: np.ndarray, log_m: np.ndarray, shapes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares for every α of ``log_m`` (n_α, 90, 90, 3) and f-only shape (K, 90, 90).

    Returns, per α and channel, the best mean squared relative residual over the shapes
    (n_α, 3), the index of that shape (n_α, 3) and the coefficients
    ``(lambert, ks F0, ks (1 − F0), A)`` (n_α, 3, 4).
    """
    w = _schlick_weight(reduced.theta_d)[..., 0]  # (1, 90): varies along θd
    n_alpha, n_shape = log_m.shape[0], shapes.shape[0]
    costs = np.zeros((n_alpha, len(CHANNELS)))
    best_shape = np.zeros((n_alpha, len(CHANNELS)), dtype=int)
    coefs = np.zeros((n_alpha, len(CHANNELS), 4))
    for c in range(len(CHANNELS)):
        sel = cells[..., c]
        n = int(sel.sum())
        if not n:
            continue
        data = reduced.mean[..., c][sel]
        scale = 1.0 / (data + reduced.eps)
        m = np.exp(log_m[..., c][:, sel])  # (n_α, n)
        w_sel = np.broadcast_to(w, sel.shape)[sel]
        # Every column, divided by the datum (a relative residual): 1, M, M w, shapes.
        z = np.concatenate([scale[None], m * scale, m * w_sel * scale, shapes[:, sel] * scale])
        target = data * scale
        # Only the blocks a problem uses: [1, M, M w] against every column, and the diagonal
        # of the shapes' block (one shape per problem). einsum rather than a BLAS product:
        # on a busy machine multi-threaded OpenBLAS oversubscribes the cores (measured:
        # the whole test 0.8 s instead of 0.3 s with one other process on two cores).
        n_lin = 1 + 2 * n_alpha
        gram_all = np.zeros((z.shape[0], z.shape[0]))
        gram_all[:n_lin] = np.einsum("kn,ln->kl", z[:n_lin], z) / n
        gram_all[n_lin:, :n_lin] = gram_all[:n_lin, n_lin:].T
        diag = np.arange(n_lin, z.shape[0])
        gram_all[diag, diag] = np.einsum("kn,kn->k", z[n_lin:], z[n_lin:]) / n
        rhs_all = np.einsum("kn,n->k", z, target) / n
        # Problem (α, shape) uses columns [1, M_α, M_α w, S_shape].
        a = np.arange(n_alpha)[:, None]
        k = np.arange(n_shape)[None, :]
        idx = np.stack(np.broadcast_arrays(0 * a, 1 + a, 1 + n_alpha + a, 1 + 2 * n_alpha + k), -1)
        gram = gram_all[idx[..., :, None], idx[..., None, :]]
        cost, coef = _nonneg_lstsq(gram, rhs_all[idx], float(target @ target) / n)
        best = np.argmin(cost, axis=1)
        costs[:, c] = cost[np.arange(n_alpha), best]
        best_shape[:, c] = best
        coefs[:, c] = coef[np.arange(n_alpha), best]
    return costs, best_shape, coefs


def fit_specular(
    reduced: Reduced, cells: np.ndarray, *, alphas: tuple[float, ...] = SPECULAR_ALPHAS
) -> SpecularFit:
    """Fit Lambert + GGX (Schlick Fresnel) + an f-only term to the reduced means.

    α is found on the cached grid ``alphas`` (total cost over channels, each channel at its
    best f-only shape), refined by a parabola through the three best nodes in log α, and the
    linear coefficients are refitted at that α with its exact φd means. See
    :class:`SpecularFit` for the model.

    Parameters
    ----------
    reduced : Reduced
        The data.
    cells : numpy.ndarray
        (90, 90, 3) bool, the cells to fit.
    alphas : tuple of float
        The α grid (log-spaced, increasing).

    Returns
    -------
    SpecularFit
    """
    shapes, shape_params = _f_lobe_shapes(reduced)
    log_m = _ggx_log_means(reduced, alphas, cells, cached=True)
    costs, _, _ = _fit_coefficients(reduced, cells, log_m, shapes)
    total = costs.sum(axis=1)
    k = int(np.argmin(total))
    log_a = np.log(np.asarray(alphas, dtype=float))
    log_alpha = log_a[k]
    if 0 < k < len(alphas) - 1:
        # Vertex of the parabola through the three nodes (uniform in log α).
        c_m, c_0, c_p = total[k - 1 : k + 2]
        curvature = c_m - 2.0 * c_0 + c_p
        if curvature > 0.0:
            step = log_a[k + 1] - log_a[k]
            log_alpha += step * float(np.clip(0.5 * (c_m - c_p) / curvature, -1.0, 1.0))
    alpha = float(np.exp(log_alpha))
    log_m = _ggx_log_means(reduced, (alpha,), cells, cached=False)
    costs, best_shape, coefs = _fit_coefficients(reduced, cells, log_m, shapes)
    lambert, ks_f0, ks_rest, amplitude = coefs[0].T  # ks F0 and ks (1 − F0)
    ks = ks_f0 + ks_rest
    f0 = np.divide(ks_f0, ks, out=np.ones_like(ks), where=ks > 0.0)
    w = _schlick_weight(reduced.theta_d)
    log_fresnel = np.log(f0 + (1.0 - f0) * w)  # finite: F ≥ w > 0 for θd > 0, F0 ≥ 0
    params = shape_params[best_shape[0]]
    return SpecularFit(
        alpha=alpha,
        lambert=lambert,
        ks=ks,
        F0=f0,
        f_amplitude=amplitude,
        f_beta=np.where(amplitude > 0.0, params[:, 0], 0.0),
        f_exponent=np.where(amplitude > 0.0, params[:, 1], 0.0),
        rms=np.sqrt(costs[0]),
        log_lobe=log_m[0] + log_fresnel,
    )


def specular_reference(stencil: Stencil, fit: SpecularFit) -> np.ndarray:
    """N_S: the N that the specular-only explanation ``fit`` gives in each cell.

    The fitted specular lobe (``fit.log_lobe``) through the data's stencil. The Lambertian
    term is left out: adding a constant to ρ does not turn ∇ρ, so it does not change N;
    neither does the lobe's scale. A channel where the fit found no specular lobe
    (``ks = 0``) gets ``N_S = 0``: a Lambertian explanation has no direction to compare with,
    and the ratio prior is then ½.

    Returns
    -------
    numpy.ndarray
        (90, 90, 3); 0 outside ``stencil.valid``.
    """
    return stencil(fit.log_lobe) * (fit.ks > 0.0)


@functools.lru_cache(maxsize=4)
def _horizon_cached(key: tuple) -> np.ndarray:
    theta_h, theta_d, phi_d = (np.frombuffer(k) for k in key)
    a = np.cos(theta_h)[:, None, None] * np.cos(theta_d)[None, :, None]
    b = np.sin(theta_h)[:, None, None] * np.sin(theta_d)[None, :, None] * np.cos(phi_d)
    ok = (a - b > 0.0) & (a + b > 0.0)
    ok.setflags(write=False)
    return ok


def _horizon(theta_h, theta_d, phi_d) -> np.ndarray:
    """(90, 90, 180) bool, both directions above the horizon at the bin angles; cached."""
    key = tuple(np.ascontiguousarray(a, dtype=float).tobytes() for a in (theta_h, theta_d, phi_d))
    return _horizon_cached(key)
