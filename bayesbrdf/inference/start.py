"""MAP start and overdispersed ensemble starts (DESIGN §6).

Everything here works in sampler coordinates ``z`` on a vectorised log posterior
``log_post(z: (W, P)) -> (W,)``; the batch dimension is used to evaluate all finite-difference
perturbations of a gradient or Hessian in one call.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "MapResult",
    "ensemble_starts",
    "find_map",
    "hessian",
]

LogPost = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class MapResult:
    """The best optimum found and the other local optima.

    Attributes
    ----------
    z : numpy.ndarray
        (P,) the maximum a posteriori point, sampler coordinates.
    log_post : float
        Its log posterior.
    optima : numpy.ndarray
        (M, P) every local optimum found, best first.
    optima_log_post : numpy.ndarray
        (M,) their log posteriors.
    n_evaluations : int
        Number of log-posterior rows evaluated.
    n_block_moves : int
        Block restarts kept (:func:`find_map`'s ``blocks``).
    starts : numpy.ndarray
        (S, P) the candidates the local searches started from.
    """

    z: np.ndarray
    log_post: float
    optima: np.ndarray
    optima_log_post: np.ndarray
    n_evaluations: int
    n_block_moves: int = 0
    starts: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))


def _gradient(log_post: LogPost, z: np.ndarray, h: np.ndarray) -> tuple[float, np.ndarray]:
    """Value and central-difference gradient of ``log_post`` at ``z``, in one batched call.

    A component is NaN where both probes are −inf (a line search's probe outside the
    support); the L-BFGS-B objective zeroes it, and in Newton steps it fails the line search.
    """
    p = z.size
    rows = np.repeat(z[None, :], 2 * p + 1, axis=0)
    idx = np.arange(p)
    rows[1 + idx, idx] += h
    rows[1 + p + idx, idx] -= h
    v = log_post(rows)
    with np.errstate(invalid="ignore"):  # -inf - -inf
        return float(v[0]), (v[1 : p + 1] - v[p + 1 :]) / (2.0 * h)


def hessian(log_post: LogPost, z: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Hessian of ``log_post`` at ``z`` by central second differences (one batched call)."""
    p = z.size
    pairs = [(i, j) for i in range(p) for j in range(i, p)]
    signs = ((1, 1), (1, -1), (-1, 1), (-1, -1))
    rows = np.repeat(z[None, :], 4 * len(pairs), axis=0)
    for n, (i, j) in enumerate(pairs):
        for s, (si, sj) in enumerate(signs):
            rows[4 * n + s, i] += si * h[i]
            rows[4 * n + s, j] += sj * h[j]
    v = log_post(rows).reshape(len(pairs), 4)
    hess = np.empty((p, p))
    for n, (i, j) in enumerate(pairs):
        hess[i, j] = hess[j, i] = (v[n, 0] - v[n, 1] - v[n, 2] + v[n, 3]) / (4.0 * h[i] * h[j])
    return hess


def find_map(
    log_post: LogPost,
    candidates: np.ndarray,
    *,
    bounds: np.ndarray,
    n_starts: int = 4,
    required: int = 0,
    maxiter: int = 40,
    newton_steps: int = 8,
    blocks: Sequence[np.ndarray] = (),
    max_passes: int = 4,
    interval: np.ndarray | None = None,
) -> MapResult:
    """Maximise the log posterior from the best few of many candidate points.

    Parameters
    ----------
    log_post : callable
        Vectorised log posterior in sampler coordinates.
    candidates : numpy.ndarray
        (C, P) candidate points (e.g. prior draws); the ``n_starts`` best start local ascents.
    bounds : numpy.ndarray
        (P, 2) bounds of the support in sampler coordinates (may be infinite).
    n_starts : int
        Number of local optimisations from the best candidates.
    required : int
        The first ``required`` candidates are started too, whatever their value (e.g. a
        start the data suggest, whose basin the best prior draws may all miss).
    maxiter : int
        Iteration cap of the L-BFGS-B run that begins each ascent.
    newton_steps : int
        Newton iterations (finite-difference Hessian, backtracking) that end each ascent:
        posteriors of thousands of cells are narrow and ill-conditioned, where L-BFGS-B
        crawls and Newton converges in a few steps. On synthetic:metal-diffraction, L-BFGS-B
        runs of 150 iterations from the five starts ended 9000-110000 nats below the optimum
        that 8 Newton steps then reached from the best of them; 40 iterations and 8 Newton
        steps from each start reach a better optimum in half the time.
    blocks : sequence of numpy.ndarray
        Index groups of parameters (e.g. one channel's) for block restarts: from the best
        optimum, each block in turn is replaced by its values in the candidate that scores
        best with them, optimised alone, then polished with the rest by Newton; the move is
        kept when it gains more than P (a gain within the posterior's typical depth, ~P/2,
        is no new mode). Passes over the blocks repeat, up to ``max_passes``, while a move
        is kept. This escapes optima that lack one block's feature (e.g. one channel's
        lobe), where restarts of every parameter at once rarely land near the mode.
    max_passes : int
        Cap on the passes of block restarts.
    interval : numpy.ndarray, optional
        (P,) bool: coordinates that are the logit of a position t in a bounded interval
        (:mod:`bayesbrdf.inference.priors`). The search moves those in t itself, inside
        [0, 1]: where the likelihood pulls a parameter towards a bound, z runs out to where
        ``dt/dz = t (1 − t)`` scales its gradient away (F0 = 0.99999 on
        synthetic:metal-diffraction, 3000 nats below the mode at 0.9), while in t the
        gradient keeps its size and the bound is a box constraint. The optimum is the same
        point (the function is only reparametrised); the result is in z.

    Returns
    -------
    MapResult
    """
    if interval is not None and np.any(interval):
        from scipy.special import expit, logit

        m = np.asarray(interval, dtype=bool)

        def to_z(t: np.ndarray) -> np.ndarray:
            z = np.array(t, dtype=float)
            z[..., m] = logit(z[..., m])
            return z

        def to_t(z: np.ndarray) -> np.ndarray:
            t = np.array(z, dtype=float)
            t[..., m] = expit(t[..., m])
            return t

        box = np.array(bounds, dtype=float)
        box[m] = (0.0, 1.0)
        in_t = find_map(
            lambda t: log_post(to_z(t)), to_t(candidates), bounds=box, n_starts=n_starts,
            required=required, maxiter=maxiter, newton_steps=newton_steps, blocks=blocks,
            max_passes=max_passes,
        )  # fmt: skip
        in_z = replace(in_t, z=to_z(in_t.z), optima=to_z(in_t.optima), starts=to_z(in_t.starts))
        return _beyond_edge(log_post, in_z, m, bounds, maxiter, newton_steps)
    values = log_post(candidates)
    n_eval = len(candidates)
    finite = np.isfinite(values)
    if not finite.any():
        raise RuntimeError("no candidate start has a finite log posterior")
    forced = [i for i in range(min(required, len(candidates))) if finite[i]]
    ranked = [i for i in np.argsort(-np.where(finite, values, -np.inf)) if i not in forced]
    chosen = forced + ranked[:n_starts]

    inner, h = _stencil(bounds)
    found, found_vals = [], []
    for c in chosen:
        x, v, n = _ascent(log_post, candidates[c], inner, h, maxiter, newton_steps)
        n_eval += n
        found.append(x)
        found_vals.append(v)
    optima = np.asarray(found)
    opt_vals = np.asarray(found_vals)
    top = int(np.argmax(opt_vals))
    # The best gets as many steps again: 8 from a far start can stop short of its optimum.
    optima[top], opt_vals[top], n_newton = _newton(log_post, optima[top], inner, h, newton_steps)
    n_eval += n_newton
    n_moves = 0
    if len(blocks):
        z, f, n_moves, n = _block_restarts(
            log_post,
            optima[top],
            opt_vals[top],
            candidates,
            blocks,
            inner,
            h,
            maxiter=maxiter,
            max_passes=max_passes,
        )
        n_eval += n
        if n_moves:
            z, f, n = _newton(log_post, z, inner, h, newton_steps)
            n_eval += n
            optima = np.vstack([z[None], optima])
            opt_vals = np.concatenate([[f], opt_vals])
    best = np.argsort(-opt_vals)
    return MapResult(
        z=optima[best[0]],
        log_post=float(opt_vals[best[0]]),
        optima=optima[best],
        optima_log_post=opt_vals[best],
        n_evaluations=n_eval,
        n_block_moves=n_moves,
        starts=candidates[chosen],
    )


def _stencil(bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box ``inner`` and finite-difference steps ``h`` of a search inside ``bounds``.

    ``inner`` is ``bounds`` shrunk by ``2 h``, so that every stencil stays inside the support.
    """
    lo, hi = bounds[:, 0], bounds[:, 1]
    width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    h = 1e-5 * np.maximum(width, 1.0)
    return np.column_stack([lo + 2 * h, hi - 2 * h]), h


#: A logit coordinate whose interval position t is this close to 0 or 1 is at the edge of the
#: search in t (whose stencil keeps t in [2e-5, 1 - 2e-5]).
T_EDGE = 1e-4


def _beyond_edge(
    log_post: LogPost,
    found: MapResult,
    interval: np.ndarray,
    bounds: np.ndarray,
    maxiter: int,
    newton_steps: int,
) -> MapResult:
    """:func:`find_map`'s result in t, continued in z where the search in t met its edge.

    The search in t holds a logit coordinate inside [2e-5, 1 − 2e-5], so a mode at F0 = 1e-9
    (a fabric's: no specular Fresnel term) is reported at 2e-5, and a start beyond the edge
    is clipped to it. In z a bound is infinitely far, so the ascent can go on: L-BFGS-B and
    Newton in z from the optimum if it is at the edge, and from each start beyond it. The
    better point is kept, so the result is never worse than the search in t's.
    """
    from scipy.special import expit

    def at_edge(z: np.ndarray) -> np.ndarray:
        t = expit(z[..., interval])
        return np.any(np.minimum(t, 1.0 - t) < T_EDGE, axis=-1)

    starts = found.starts[at_edge(found.starts)]
    n_eval = found.n_evaluations
    if at_edge(found.z):
        starts = np.vstack([found.z[None], starts])
    if not len(starts):
        return found
    inner, h = _stencil(bounds)
    best_z, best_f = found.z, found.log_post
    for z0 in starts:
        x, v, n = _ascent(log_post, z0, inner, h, maxiter, newton_steps)
        n_eval += n
        if v > best_f:
            best_z, best_f = x, v
    if best_f == found.log_post:
        return replace(found, n_evaluations=n_eval)
    return replace(
        found,
        z=best_z,
        log_post=best_f,
        optima=np.vstack([best_z[None], found.optima]),
        optima_log_post=np.concatenate([[best_f], found.optima_log_post]),
        n_evaluations=n_eval,
    )


def _ascent(
    log_post: LogPost,
    z0: np.ndarray,
    inner: np.ndarray,
    h: np.ndarray,
    maxiter: int,
    newton_steps: int,
    block: np.ndarray | None = None,
) -> tuple[np.ndarray, float, int]:
    """A local ascent: L-BFGS-B from ``z0`` (of ``block`` only), then Newton on every coordinate.

    Returns (z, value, evaluations).
    """
    x, _, n = _lbfgs(log_post, z0, inner, h, maxiter, block)
    x, v, n_newton = _newton(log_post, x, inner, h, newton_steps)
    return x, v, n + n_newton


def _lbfgs(
    log_post: LogPost,
    z0: np.ndarray,
    inner: np.ndarray,
    h: np.ndarray,
    maxiter: int,
    block: np.ndarray | None = None,
) -> tuple[np.ndarray, float, int]:
    """L-BFGS-B ascent from ``z0`` inside ``inner`` (of ``block`` only, the rest held).

    Returns (z, value, evaluations).
    """
    from scipy.optimize import minimize

    idx = np.arange(z0.size) if block is None else np.asarray(block)
    base = np.clip(z0, inner[:, 0], inner[:, 1])
    counter = {"n": 0}

    def sub(xb: np.ndarray) -> np.ndarray:
        rows = np.repeat(base[None], xb.shape[0], axis=0)
        rows[:, idx] = xb
        return log_post(rows)

    def fun(xb: np.ndarray) -> tuple[float, np.ndarray]:
        v, g = _gradient(sub, xb, h[idx])
        counter["n"] += 2 * xb.size + 1
        if not np.isfinite(v):
            return 1e300, np.zeros_like(xb)
        return -v, -np.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)

    res = minimize(
        fun,
        base[idx],
        jac=True,
        method="L-BFGS-B",
        bounds=[tuple(b) for b in inner[idx]],
        options={"maxiter": maxiter},
    )
    z = base.copy()
    z[idx] = res.x
    return z, float(-res.fun), counter["n"]


def _block_restarts(
    log_post: LogPost,
    z: np.ndarray,
    f: float,
    candidates: np.ndarray,
    blocks: Sequence[np.ndarray],
    inner: np.ndarray,
    h: np.ndarray,
    *,
    maxiter: int,
    max_passes: int,
) -> tuple[np.ndarray, float, int, int]:
    """The block restarts of :func:`find_map`; returns (z, value, moves kept, evaluations)."""
    min_gain = float(z.size)
    n_moves = n_eval = 0
    for _ in range(max_passes):
        moved = False
        for block in blocks:
            rows = np.repeat(z[None], len(candidates), axis=0)
            rows[:, block] = candidates[:, block]
            values = log_post(rows)
            n_eval += len(rows)
            if not np.isfinite(values).any():
                continue
            best_row = rows[int(np.nanargmax(values))]
            x, v, n = _ascent(log_post, best_row, inner, h, maxiter, 4, block)
            n_eval += n
            if v > f + min_gain:
                z, f, moved = x, v, True
                n_moves += 1
        if not moved:
            break
    return z, f, n_moves, n_eval


#: Newton stops when a step gains fewer nats than this: far inside the posterior's width (a
#: parameter 1 sd from the mode costs 0.5 nats).
NEWTON_TOL = 1e-3


def _newton(
    log_post: LogPost, z: np.ndarray, inner: np.ndarray, h: np.ndarray, steps: int
) -> tuple[np.ndarray, float, int]:
    """Damped Newton ascent from ``z``, kept inside ``inner``; returns (z, value, evaluations)."""
    f, g = _gradient(log_post, z, h)
    n_eval = 2 * z.size + 1
    for _ in range(steps):
        hess = hessian(log_post, z, h)
        n_eval += 2 * z.size * (z.size + 1)
        vals, vecs = np.linalg.eigh(-0.5 * (hess + hess.T))
        # Saddle-free: |λ|, so a direction of negative curvature is climbed, not jumped along;
        # the floor is far below the data's condition numbers (in t, kd and F0 have curvatures
        # ~1e10 beside sigma0's ~1e4: a floor of 1e-8 of the largest cut sigma0's steps, and
        # Newton crept 143 nats below the mode on synthetic:metal-no-diffraction).
        vals = np.abs(vals)
        vals = np.maximum(vals, 1e-14 * max(vals.max(), 1e-300))
        step = vecs @ ((vecs.T @ g) / vals)
        t, improved = 1.0, False
        for _ in range(20):
            cand = np.clip(z + t * step, inner[:, 0], inner[:, 1])
            fc = float(log_post(cand[None])[0])
            n_eval += 1
            if np.isfinite(fc) and fc > f:
                improved = True
                break
            t *= 0.5
        if not improved:
            break
        gain = fc - f
        z, f = cand, fc
        f, g = _gradient(log_post, z, h)
        n_eval += 2 * z.size + 1
        if gain < NEWTON_TOL:
            break
    return z, f, n_eval


def ensemble_starts(
    log_post: LogPost,
    map_result: MapResult,
    *,
    n_ensembles: int,
    n_walkers: int,
    bounds: np.ndarray,
    rng: np.random.Generator,
    inflate: float = 4.0,
    ball: float = 1e-2,
) -> np.ndarray:
    """Overdispersed starting points: one centre per ensemble, walkers in a small ball around it.

    Each ensemble's centre is a draw from the Laplace approximation at the MAP with its
    covariance inflated by ``inflate`` (DESIGN §6), redrawn until its log posterior is finite.
    Walkers sit in a ball of ``ball`` times the Laplace standard deviations around the centre,
    every one inside the support with a finite log posterior.

    Returns
    -------
    numpy.ndarray
        (n_ensembles, n_walkers, P) starting points in sampler coordinates.
    """
    z0 = map_result.z
    p = z0.size
    lo, hi = bounds[:, 0], bounds[:, 1]
    width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    h = 1e-4 * np.maximum(width, 1.0)
    # Bounds are finite only for identity coordinates with a bounded support (logit and log
    # coordinates span the real line). At a MAP on such a bound the stencil leaves the support
    # (-inf - -inf = NaN there); _laplace_covariance zeroes those entries, so the NaNs are
    # expected, not a warning.
    with np.errstate(invalid="ignore"):
        hess = hessian(log_post, z0, h)
    cov = _laplace_covariance(hess, width)
    chol = np.linalg.cholesky(inflate * cov)
    sd = np.sqrt(np.diag(cov))

    def draw(centre, scale_chol, n):
        out = np.empty((0, p))
        for attempt in range(200):
            # A MAP on a finite bound can leave nearly every draw outside the support:
            # after every 10 fruitless rounds, halve the scale (no change when draws land).
            scale = scale_chol * 0.5 ** (attempt // 10)
            cand = centre + rng.standard_normal((4 * n, p)) @ scale.T
            inside = np.all((cand > lo) & (cand < hi), axis=1)
            cand = cand[inside]
            if len(cand):
                cand = cand[np.isfinite(log_post(cand))]
            out = np.vstack([out, cand])
            if len(out) >= n:
                return out[:n]
        raise RuntimeError("could not place starting points with a finite log posterior")

    starts = np.empty((n_ensembles, n_walkers, p))
    for k in range(n_ensembles):
        centre = draw(z0, chol, 1)[0]
        starts[k] = draw(centre, np.diag(ball * sd), n_walkers)
    return starts


def _laplace_covariance(hess: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Inverse of the negative Hessian, with eigenvalues clipped so it is positive definite."""
    a = -0.5 * (hess + hess.T)
    a = np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)
    vals, vecs = np.linalg.eigh(a)
    floor = 1.0 / (0.1 * np.max(width)) ** 2  # no direction wider than a tenth of the support
    vals = np.maximum(vals, floor)
    return (vecs / vals) @ vecs.T
