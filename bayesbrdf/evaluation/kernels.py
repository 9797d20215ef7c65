"""Compiled (numba) kernels behind :mod:`bayesbrdf.evaluation.plan` (DESIGN §4).

Importing this module imports numba, so only :func:`~bayesbrdf.evaluation.plan.compile_plan` does.
Everything here works on plain arrays prepared by the plan; the readable formulas live in
:mod:`bayesbrdf.physics`, and the tests check these kernels against them.

How the kernel is organised
---------------------------
One call evaluates every walker at every point of a scene. The work is split into tasks of one
walker times one *tile* of consecutive points; each task runs in stages over small buffers
(channel-major, so that every inner loop is a plain elementwise loop that LLVM vectorises):

1. specular φd means ``M = mean over the cell's φd samples of G / (4 cos θi cos θo)``, either
   summed over the samples or read from the per-cell cubic spline in log α; for the
   ``tabulated`` NDF, summed over each row's nodes (its Gauss rule in t², or all its bins) with
   ``cos θ Λ`` interpolated linearly on the walker's grid (uniform in sqrt(cos θ));
2. the NDF ``D(θh)`` (``tabulated``: read from the walker's D at the scene's distinct θh)
   and the Fresnel factor ``F_c(θd)``;
3. the diffraction terms ``S_t = (1 + q_t x²)^e_t`` (one term per channel, or per channel and
   band), mixed into the channels with per-walker weights (amplitudes, band weights, 16π²/λ⁴);
4. the sum ``ρ = kd/π + ks F D M + diffraction`` and, for the likelihood, ``log(ρ + ε)`` and the
   Gaussian terms, summed per task.

numba has no vectorised ``exp``/``log`` on this platform (no SVML), and a libm call per element
costs ~10 ns and stops vectorisation, so :func:`exp_` and :func:`log_` implement them with the
fdlibm polynomials (≤ 1 ulp from numpy) in plain arithmetic that LLVM vectorises inside any
loop. Divisions need ``error_model="numpy"`` (no zero-division checks), otherwise loops are not
vectorised either.

Threads: the kernels are serial and release the GIL; the plan runs one call per thread on
interleaved shares of the tasks (Python threads, so no numba threading layer is involved and
compilation stays short). Sums are taken per task, then over tasks in a fixed order, so the
result does not depend on the number of threads.
"""

import math
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = [
    "DIFF_NONE",
    "DIFF_PSD",
    "DIFF_RAYLEIGH_RICE",
    "FRESNEL_CONDUCTOR",
    "FRESNEL_DIELECTRIC",
    "FRESNEL_FIXED",
    "FRESNEL_NONE",
    "FRESNEL_SCHLICK",
    "MASK_HEIGHT_CORRELATED",
    "MASK_SEPARABLE",
    "MODE_COMPONENTS",
    "MODE_LOGLIKE",
    "MODE_LOG_RHO",
    "MODE_POINTWISE",
    "MODE_RHO",
    "NDF_BECKMANN",
    "NDF_GGX",
    "NDF_NONE",
    "NDF_TABULATED",
    "Data",
    "Points",
    "Samples",
    "Switches",
    "Walkers",
    "direct_means",
    "exp_",
    "log_",
    "run_plan",
    "tabulated_walkers",
]

# ---- switches (plain ints, so that one compiled kernel serves every model) -------------------

NDF_NONE, NDF_GGX, NDF_BECKMANN, NDF_TABULATED = 0, 1, 2, 3
MASK_HEIGHT_CORRELATED, MASK_SEPARABLE = 0, 1
FRESNEL_NONE, FRESNEL_SCHLICK, FRESNEL_CONDUCTOR, FRESNEL_DIELECTRIC, FRESNEL_FIXED = 0, 1, 2, 3, 4
DIFF_NONE, DIFF_PSD, DIFF_RAYLEIGH_RICE = 0, 1, 2
#: MODE_LOG_RHO: the log-likelihood sums, and ``log(ρ + ε)`` written to ``out`` on the way.
MODE_RHO, MODE_COMPONENTS, MODE_LOGLIKE, MODE_POINTWISE, MODE_LOG_RHO = 0, 1, 2, 3, 4

_LOG_2PI = math.log(2.0 * math.pi)
_INV_PI = 1.0 / math.pi
_INV_SQRT_PI = 1.0 / math.sqrt(math.pi)


_NO_INDEX = np.zeros(0, dtype=np.int64)
_NO_PTR = np.zeros(1, dtype=np.int64)
_NO_VALUES = np.zeros(0)
_NO_TABLE = np.zeros((0, 0))


class Switches(NamedTuple):
    """What a plan evaluates: ints, the ``MODE_*``, ``NDF_*``, ``FRESNEL_*``... constants."""

    mode: int
    tile: int
    has_lambert: int
    ndf: int
    masking: int
    fresnel: int
    diffraction: int
    #: rayleigh-rice only: multiply by the model's Fresnel factor, Q = F(θd).
    rr_fresnel: int
    #: 1 when the specular φd means come from the α spline (with direct sums as fallback).
    table: int
    #: 1 when some row has valid φd samples below the horizon (where every lobe is 0).
    partial_up: int


class Points(NamedTuple):
    """Parameter-free per-point quantities, shape (n,) unless noted."""

    cos2_h: np.ndarray  # cos²θh
    sin2_h: np.ndarray  # sin²θh
    tan2_h: np.ndarray  # tan²θh (inf where cos θh <= 0), for Beckmann
    m4logc_h: np.ndarray  # −4 log cos θh (0 where cos θh <= 0), for Beckmann
    cos_d: np.ndarray  # cos θd
    q5_d: np.ndarray  # (1 − cos θd)⁵, for Schlick
    x2: np.ndarray  # (2 sin θh cos θd)², i.e. (f λ)²
    d_zero: np.ndarray  # 1.0 where D must be 0 (cos θh <= 0), else 0.0
    row_ptr: np.ndarray  # (n + 1,) int64: rows (φd sample sets) of point p are row_ptr[p]..[p+1]
    row_of: np.ndarray  # (3, n) int64: the row each channel of each point uses
    rr_mean: np.ndarray  # (R,) mean of max(cos θi, 0) max(cos θo, 0) over a row's samples
    up_frac: np.ndarray  # (R,) share of a row's samples with both directions above the horizon
    fixed_f: np.ndarray  # (3, n) Fresnel factor when it is parameter-free, else (3, 0)
    term_factor: np.ndarray  # (T, n) per-point factor of each diffraction term, else (0, 0)
    th_index: np.ndarray = _NO_INDEX  # (n,) int64 column of Walkers.d_tab (tabulated), or (0,)


class Samples(NamedTuple):
    """φd samples of every row, dense (S, R), weight 0 on padding and below-horizon samples."""

    cos_i: np.ndarray
    cos_o: np.ndarray
    weight: np.ndarray
    #: (n_intervals, 4, R) cubic coefficients of log M in log α (highest power first), or
    #: (0, 4, R) when the plan does not tabulate.
    coef: np.ndarray
    #: ``tabulated`` NDF: nodes of row r are node_ptr[r] .. node_ptr[r + 1] (else (1,) zeros),
    #: with weights, cosines, and grid cell (int64) and fraction of each cosine.
    node_ptr: np.ndarray = _NO_PTR
    node_w: np.ndarray = _NO_VALUES
    node_ci: np.ndarray = _NO_VALUES
    node_co: np.ndarray = _NO_VALUES
    node_ii: np.ndarray = _NO_INDEX
    node_fi: np.ndarray = _NO_VALUES
    node_io: np.ndarray = _NO_INDEX
    node_fo: np.ndarray = _NO_VALUES


class Walkers(NamedTuple):
    """Per-walker constants, derived from θ by the plan."""

    kd_pi: np.ndarray  # (W, 3) kd / π
    alpha: np.ndarray  # (W,)
    ks: np.ndarray  # (W,)
    fres: np.ndarray  # (W, 6) F0_RGB | n_R k_R n_G k_G n_B k_B | eta
    tab_i: np.ndarray  # (W,) int64 spline interval, −1 to sum the samples directly
    tab_t: np.ndarray  # (W,) log α − node[tab_i]
    q: np.ndarray  # (W, T) diffraction terms: S_t = (1 + q_t x²)^e_t
    e: np.ndarray  # (W, T)
    mix: np.ndarray  # (W, 3, T) channel c gets Σ_t mix[c, t] S_t
    sigma2: np.ndarray  # (W,) σ0²
    d_tab: np.ndarray = _NO_TABLE  # (W, U) tabulated NDF: D at the distinct θh, else (W, 0)
    c_lambda: np.ndarray = _NO_TABLE  # (W, G) tabulated NDF: cos θ Λ on the grid, else (W, 0)


class Data(NamedTuple):
    """Observations for the likelihood modes, channel-major (3, n); (3, 0) otherwise."""

    y: np.ndarray
    s2_noise: np.ndarray
    mask: np.ndarray  # bool


# ---- vectorisable exp and log ----------------------------------------------------------------
# The polynomials and constants of fdlibm's e_exp.c and e_log.c (Sun Microsystems, freely
# distributable), as in most libms.

_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_P1 = 1.66666666666666019037e-01
_P2 = -2.77777777770155933842e-03
_P3 = 6.61375632143793436117e-05
_P4 = -1.65339022054652515390e-06
_P5 = 4.13813679705723846039e-08
_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
_SQRT2 = 1.4142135623730951
_EXP_LOW, _EXP_HIGH = -708.0, 709.78
_MANTISSA = 0x000FFFFFFFFFFFFF
_ONE_BITS = 0x3FF0000000000000
_MIN_NORMAL_BITS = 0x0010000000000000

# 1/n for the log1p series of _log_variance, and where it is used.
_R3, _R4, _R5, _R6, _R7, _R8, _R9, _R10 = (1.0 / n for n in range(3, 11))
_Z_SERIES = 1.0 / 64.0

_JIT = {"cache": True, "error_model": "numpy"}


@intrinsic
def _float_bits(typingctx, x):
    """The IEEE-754 bits of a float64, as an int64 (a bit cast, no conversion)."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, b):
    """The float64 whose IEEE-754 bits are the int64 ``b``."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@njit(**_JIT)
def exp_(x):
    """``exp(x)`` within 1 ulp; 0 below −708, inf above 709.78, NaN kept (vectorisable)."""
    xc = min(max(x, _EXP_LOW), 709.0)
    k = np.floor(xc * _INV_LN2 + 0.5)  # x = k ln2 + r, |r| <= ln2 / 2
    hi = xc - k * _LN2_HI
    lo = k * _LN2_LO
    r = hi - lo
    r2 = r * r
    c = r - r2 * (_P1 + r2 * (_P2 + r2 * (_P3 + r2 * (_P4 + r2 * _P5))))
    two_k = _bits_float((np.int64(k) + 1023) << 52)
    y = (1.0 - ((lo - (r * c) / (2.0 - c)) - hi)) * two_k
    y = 0.0 if x < _EXP_LOW else y
    y = np.inf if x > _EXP_HIGH else y
    return x if x != x else y


@njit(**_JIT)
def log_(x):
    """``log(x)`` within 1 ulp; −inf at 0, NaN below 0 and for NaN, inf at inf (vectorisable).

    Subnormal inputs are read as the smallest normal number (log ≈ −708.4).
    """
    b = max(_float_bits(x), _MIN_NORMAL_BITS)
    e = np.float64((b >> 52) - 1023)
    m = _bits_float((b & _MANTISSA) | _ONE_BITS)  # x = 2^e m, m in [1, 2)
    big = m > _SQRT2
    m = 0.5 * m if big else m
    e = e + 1.0 if big else e
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7))) + w * (_LG2 + w * (_LG4 + w * _LG6))
    hfsq = 0.5 * f * f
    v = e * _LN2_HI - ((hfsq - (s * (hfsq + r) + e * _LN2_LO)) - f)
    v = np.inf if x == np.inf else v
    v = -np.inf if x == 0.0 else v
    return v if x >= 0.0 else np.nan


# ---- specular φd means ----------------------------------------------------------------------


@njit(**_JIT)
def _beckmann_c_lambda(c, alpha):
    """``cos θ · Λ(θ)`` of Beckmann, finite at grazing (→ α sin θ / (2√π)) and 0 at normal."""
    s = math.sqrt(max(1.0 - c * c, 0.0))
    if s == 0.0:
        return 0.0
    a = c / (alpha * s)
    v = 0.5 * (math.exp(-a * a) * alpha * s * _INV_SQRT_PI - c * math.erfc(a))
    return max(v, 0.0)


@njit(**_JIT)
def _direct_means(alpha, ndf, masking, smp, r0, nr, out):
    """``out[r] = Σ_s w G / (4 cos θi cos θo)`` over the samples of rows r0..r0+nr.

    Written through ``A = cos θ (1 + 2Λ)`` forms that stay finite at the horizon: for GGX,
    ``A = sqrt(cos² + α² sin²)`` and ``4 cos θi cos θo / G`` is ``2 (co Ai + ci Ao)``
    (height-correlated) or ``(ci + Ai)(co + Ao)`` (separable).
    """
    ci, co, w = smp.cos_i, smp.cos_o, smp.weight
    n_samples = ci.shape[0]
    a2 = alpha * alpha
    for r in range(nr):
        out[r] = 0.0
    if ndf == NDF_GGX and masking == MASK_HEIGHT_CORRELATED:
        for s in range(n_samples):
            for r in range(nr):
                c_i, c_o = ci[s, r0 + r], co[s, r0 + r]
                a_i = math.sqrt(c_i * c_i + a2 * (1.0 - c_i * c_i))
                a_o = math.sqrt(c_o * c_o + a2 * (1.0 - c_o * c_o))
                out[r] += w[s, r0 + r] / (2.0 * (c_o * a_i + c_i * a_o))
    elif ndf == NDF_GGX:
        for s in range(n_samples):
            for r in range(nr):
                c_i, c_o = ci[s, r0 + r], co[s, r0 + r]
                a_i = math.sqrt(c_i * c_i + a2 * (1.0 - c_i * c_i))
                a_o = math.sqrt(c_o * c_o + a2 * (1.0 - c_o * c_o))
                out[r] += w[s, r0 + r] / ((c_i + a_i) * (c_o + a_o))
    else:  # Beckmann: erfc has no vectorised form, so this loop stays scalar
        for r in range(nr):
            acc = 0.0
            for s in range(n_samples):
                wt = w[s, r0 + r]
                if wt == 0.0:
                    continue
                c_i, c_o = ci[s, r0 + r], co[s, r0 + r]
                l_i = _beckmann_c_lambda(c_i, alpha)
                l_o = _beckmann_c_lambda(c_o, alpha)
                if masking == MASK_HEIGHT_CORRELATED:
                    acc += wt / (4.0 * (c_i * c_o + c_o * l_i + c_i * l_o))
                else:
                    acc += wt / (4.0 * (c_i + l_i) * (c_o + l_o))
            out[r] = acc


@njit(nogil=True, **_JIT)
def direct_means(alphas, ndf, masking, smp, out, block, n_blocks):
    """Specular φd means of every row at every α, into ``out`` (n_alpha, R).

    For building the α spline; rows are split in chunks of 256, and this call does chunks
    block, block + n_blocks, ... (so that threads can share the work).
    """
    n_rows = smp.cos_i.shape[1]
    chunk = 256
    n_chunks = (n_rows + chunk - 1) // chunk
    for task in range(block, alphas.size * n_chunks, n_blocks):
        a, ch = task // n_chunks, task % n_chunks
        r0 = ch * chunk
        _direct_means(alphas[a], ndf, masking, smp, r0, min(chunk, n_rows - r0), out[a, r0:])


@njit(**_JIT)
def _tabulated_means(masking, smp, cl, r0, nr, out):
    """``out[r] = Σ_k w_k G / (4 cos θi cos θo)`` over the nodes of rows r0..r0+nr.

    ``cl`` (G,) is the walker's ``cos θ Λ`` grid, read at each node's precomputed cell and
    fraction; the A-forms ``ci co + co cΛi + ci cΛo`` (height-correlated) and
    ``(ci + cΛi)(co + cΛo)`` (separable) stay finite at the horizon.
    """
    for r in range(nr):
        q = r0 + r
        acc = 0.0
        for k in range(smp.node_ptr[q], smp.node_ptr[q + 1]):
            i, j = smp.node_ii[k], smp.node_io[k]
            l_i = cl[i] + smp.node_fi[k] * (cl[i + 1] - cl[i])
            l_o = cl[j] + smp.node_fo[k] * (cl[j + 1] - cl[j])
            c_i, c_o = smp.node_ci[k], smp.node_co[k]
            if masking == MASK_HEIGHT_CORRELATED:
                acc += smp.node_w[k] / (4.0 * (c_i * c_o + c_o * l_i + c_i * l_o))
            else:
                acc += smp.node_w[k] / (4.0 * (c_i + l_i) * (c_o + l_o))
        out[r] = acc


@njit(nogil=True, **_JIT)
def tabulated_walkers(full, basis_nodes, norm_weight, basis_points, beyond, c_lambda_t, d_tab, cl):
    """Per walker: D at the distinct θh and ``cos θ Λ`` on the grid of a tabulated NDF.

    ``log D = full @ basis − log Z`` with ``Z = norm_weight · exp(full @ basis_nodes)``
    (max-shifted), ``cl = D_nodes @ c_lambda_t``. Serial plain loops: a BLAS call here would
    start threads of its own on every likelihood call.

    Parameters
    ----------
    full : (W, K) spline coefficients (c_0 = 0 included).
    basis_nodes : (K, N) basis at the quadrature nodes; norm_weight : (N,).
    basis_points : (K, U) basis at the distinct θh; beyond : (U,) bool, θh > π/2 (D = 0).
    c_lambda_t : (N, G) the projected-area matrix, transposed.
    d_tab : (W, U) and cl : (W, G) outputs.
    """
    n_w, n_k = full.shape
    n_nodes, n_grid = c_lambda_t.shape
    n_u = basis_points.shape[1]
    s = np.empty(n_nodes)
    for w in range(n_w):
        s[:] = 0.0
        for k in range(n_k):
            ck = full[w, k]
            for j in range(n_nodes):
                s[j] += ck * basis_nodes[k, j]
        top = s.max()
        z = 0.0
        for j in range(n_nodes):
            s[j] = exp_(s[j] - top)
            z += s[j] * norm_weight[j]
        inv_z = 1.0 / z
        log_z = top + math.log(z)
        for g in range(n_grid):
            cl[w, g] = 0.0
        for j in range(n_nodes):
            dj = s[j] * inv_z
            if dj == 0.0:
                continue
            for g in range(n_grid):
                cl[w, g] += dj * c_lambda_t[j, g]
        for u in range(n_u):
            acc = -log_z
            for k in range(n_k):
                acc += full[w, k] * basis_points[k, u]
            d_tab[w, u] = 0.0 if beyond[u] else exp_(acc)


# ---- one task: one walker, one tile of points ------------------------------------------------


@njit(**_JIT)
def _fresnel(sw, pts, wk, w, p0, npt, out):
    """``out[c, j] = F_c(θd)`` of points p0..p0+npt (out is (3, tile))."""
    kind = sw.fresnel
    for c in range(3):
        if kind == FRESNEL_SCHLICK:
            f0 = wk.fres[w, c]
            for j in range(npt):
                out[c, j] = f0 + (1.0 - f0) * pts.q5_d[p0 + j]
        elif kind == FRESNEL_FIXED:
            for j in range(npt):
                out[c, j] = pts.fixed_f[c, p0 + j]
        elif kind == FRESNEL_CONDUCTOR:
            n, k = wk.fres[w, 2 * c], wk.fres[w, 2 * c + 1]
            n2k2 = n * n * k * k
            for j in range(npt):
                out[c, j] = _conductor(pts.cos_d[p0 + j], n * n - k * k, n2k2)
        elif kind == FRESNEL_DIELECTRIC:
            eta = wk.fres[w, 0]
            for j in range(npt):
                out[c, j] = _dielectric(pts.cos_d[p0 + j], eta)
        else:
            for j in range(npt):
                out[c, j] = 1.0


@njit(**_JIT)
def _conductor(c, n2mk2, n2k2):
    """Exact unpolarised conductor Fresnel (the real form of (Rs + Rp)/2, as in PBRT).

    ``a²`` is computed without cancellation when ``t0 = n² − k² − sin²θ < 0`` (k ≫ n).
    """
    s2 = 1.0 - c * c
    t0 = n2mk2 - s2
    a2b2 = math.sqrt(t0 * t0 + 4.0 * n2k2)
    a2 = 0.5 * (a2b2 + t0) if t0 >= 0.0 else 2.0 * n2k2 / (a2b2 - t0)
    a = math.sqrt(a2)
    t1 = a2b2 + c * c
    t2 = 2.0 * c * a
    rs = (t1 - t2) / (t1 + t2)
    t3 = c * c * a2b2 + s2 * s2
    t4 = t2 * s2
    f = 0.5 * rs * (1.0 + (t3 - t4) / (t3 + t4))
    f = 0.0 if t1 + t2 == 0.0 else f  # n = 1, k = 0 at grazing: a matched interface
    return min(max(f, 0.0), 1.0)


@njit(**_JIT)
def _dielectric(c, eta):
    """Exact unpolarised dielectric Fresnel (as :func:`bayesbrdf.physics.fresnel`)."""
    g2 = eta * eta + c * c - 1.0
    g = math.sqrt(max(g2, 0.0))
    gpc = g + c
    r = (g - c) / gpc
    q = (c * gpc - 1.0) / (c * (g - c) + 1.0)
    f = 0.5 * r * r * (1.0 + q * q)
    f = f if gpc > 0.0 else 0.0
    f = 1.0 if (g2 <= 0.0 and eta < 1.0) else f
    return min(max(f, 0.0), 1.0)


@njit(**_JIT)
def _ndf(sw, pts, wk, w, alpha, p0, npt, out):
    """``out[j] = D(θh)`` of points p0..p0+npt."""
    a2 = alpha * alpha
    if sw.ndf == NDF_GGX:
        for j in range(npt):
            den = pts.sin2_h[p0 + j] + a2 * pts.cos2_h[p0 + j]
            d = a2 * _INV_PI / (den * den)
            out[j] = 0.0 if pts.d_zero[p0 + j] > 0.0 else d
    elif sw.ndf == NDF_TABULATED:  # the plan put D at the distinct θh in d_tab
        for j in range(npt):
            out[j] = wk.d_tab[w, pts.th_index[p0 + j]]
    else:  # Beckmann, through its logarithm: underflows cleanly to 0
        log_norm = math.log(math.pi * a2)
        for j in range(npt):
            out[j] = exp_(pts.m4logc_h[p0 + j] - pts.tan2_h[p0 + j] / a2 - log_norm)


@njit(**_JIT)
def _diffraction(sw, pts, wk, w, p0, npt, fbuf, out, terms):
    """``out[c, j]`` = the diffraction lobe of points p0..p0+npt in channel c."""
    n_terms = wk.q.shape[1]
    # (1 + (b f)²)^e. log(1 + u) to absolute 1e-16 is all S needs (no log1p); u is capped at
    # 1e300 so that an absurd b f still gives ~0 (≤ 1e-150). One transcendental per loop: LLVM
    # does not vectorise a loop body with both.
    m = n_terms * npt
    for t in range(n_terms):
        qt, et = wk.q[w, t], wk.e[w, t]
        k = t * npt
        for j in range(npt):
            terms[k + j] = et * log_(1.0 + min(qt * pts.x2[p0 + j], 1e300))
    for k in range(m):
        terms[k] = exp_(terms[k])
    if pts.term_factor.shape[0] > 0:
        for t in range(n_terms):
            for j in range(npt):
                terms[t * npt + j] *= pts.term_factor[t, p0 + j]
    for c in range(3):
        out[c, :npt] = 0.0
        for t in range(n_terms):
            mct = wk.mix[w, c, t]
            if mct == 0.0:
                continue
            for j in range(npt):
                out[c, j] += mct * terms[t * npt + j]
    if sw.diffraction == DIFF_RAYLEIGH_RICE:  # × φd mean of cos θi cos θo (× Q = F)
        for c in range(3):
            for j in range(npt):
                g = pts.rr_mean[pts.row_of[c, p0 + j]]
                out[c, j] *= g * fbuf[c, j] if sw.rr_fresnel else g
    elif sw.partial_up:  # the lobe is 0 at samples below the horizon
        for c in range(3):
            for j in range(npt):
                out[c, j] *= pts.up_frac[pts.row_of[c, p0 + j]]


@njit(**_JIT)
def _sum(x, n):
    """``sum(x[:n])`` with four interleaved accumulators (fast, and in a fixed order)."""
    a0 = a1 = a2 = a3 = 0.0
    m = n - n % 4
    for i in range(0, m, 4):
        a0 += x[i]
        a1 += x[i + 1]
        a2 += x[i + 2]
        a3 += x[i + 3]
    for i in range(m, n):
        a0 += x[i]
    return (a0 + a1) + (a2 + a3)


@njit(**_JIT)
def _log_variance(sigma2, s2_noise, p0, npt, out):
    """``out[c·npt + j] = log(σ0² + s2_noise[c, p0 + j])``.

    Usually the measurement noise is small against σ0; where ``z = s2_noise/σ0² <= 1/64`` this
    is ``log σ0² + log1p(z)`` with a 10-term series for log1p (truncation < 1e-20), far
    cheaper than a log per entry. The other entries get a log afterwards.
    """
    if not sigma2 > 0.0:
        for c in range(3):
            for j in range(npt):
                out[c * npt + j] = log_(sigma2 + s2_noise[c, p0 + j])
        return
    log_s0 = math.log(sigma2)
    inv = 1.0 / sigma2
    n_large = 0
    for c in range(3):
        for j in range(npt):
            z = s2_noise[c, p0 + j] * inv
            n_large += z > _Z_SERIES
            p = _R9 - z * _R10
            p = _R7 - z * (_R8 - z * p)
            p = _R5 - z * (_R6 - z * p)
            p = _R3 - z * (_R4 - z * p)
            out[c * npt + j] = log_s0 + z * (1.0 - z * (0.5 - z * p))
    if n_large:
        for c in range(3):
            for j in range(npt):
                if s2_noise[c, p0 + j] * inv > _Z_SERIES:
                    out[c * npt + j] = log_(sigma2 + s2_noise[c, p0 + j])


@njit(**_JIT)
def _task(sw, pts, smp, wk, data, eps, w, p0, npt, out, buf):
    """Evaluate walker w on points p0..p0+npt; return the task's log-likelihood sum."""
    mbuf, dbuf, fbuf, lamb, spec, diff, wide, wide2 = buf
    has_fresnel = sw.fresnel != FRESNEL_NONE
    if has_fresnel:
        _fresnel(sw, pts, wk, w, p0, npt, fbuf)

    if sw.ndf != NDF_NONE:
        r0 = pts.row_ptr[p0]
        nr = pts.row_ptr[p0 + npt] - r0
        alpha = wk.alpha[w]
        if sw.ndf == NDF_TABULATED:
            _tabulated_means(sw.masking, smp, wk.c_lambda[w], r0, nr, mbuf)
        elif sw.table and wk.tab_i[w] >= 0:
            i, t = wk.tab_i[w], wk.tab_t[w]
            c3, c2, c1, c0 = smp.coef[i, 0], smp.coef[i, 1], smp.coef[i, 2], smp.coef[i, 3]
            for r in range(nr):
                q = r0 + r
                mbuf[r] = ((c3[q] * t + c2[q]) * t + c1[q]) * t + c0[q]
            for r in range(nr):
                mbuf[r] = exp_(mbuf[r])
        else:
            _direct_means(alpha, sw.ndf, sw.masking, smp, r0, nr, mbuf)
        _ndf(sw, pts, wk, w, alpha, p0, npt, dbuf)
        ks = wk.ks[w]
        for c in range(3):
            for j in range(npt):
                f = fbuf[c, j] if has_fresnel else 1.0
                spec[c, j] = ks * f * dbuf[j] * mbuf[pts.row_of[c, p0 + j] - r0]
    else:
        spec[:, :npt] = 0.0

    if sw.diffraction != DIFF_NONE:
        _diffraction(sw, pts, wk, w, p0, npt, fbuf, diff, wide)
    else:
        diff[:, :npt] = 0.0

    for c in range(3):
        kd = wk.kd_pi[w, c] if sw.has_lambert else 0.0
        if sw.partial_up:
            for j in range(npt):
                lamb[c, j] = kd * pts.up_frac[pts.row_of[c, p0 + j]]
        else:
            lamb[c, :npt] = kd

    if sw.mode == MODE_COMPONENTS:
        for c in range(3):
            for j in range(npt):
                out[0, w, p0 + j, c] = lamb[c, j]
                out[1, w, p0 + j, c] = spec[c, j]
                out[2, w, p0 + j, c] = diff[c, j]
        return 0.0
    if sw.mode == MODE_RHO:
        for c in range(3):
            for j in range(npt):
                out[0, w, p0 + j, c] = lamb[c, j] + spec[c, j] + diff[c, j]
        return 0.0

    # Gaussian log-likelihood of y = log(ρ + ε).
    sigma2 = wk.sigma2[w]
    for c in range(3):
        for j in range(npt):
            wide[c * npt + j] = log_(lamb[c, j] + spec[c, j] + diff[c, j] + eps)
    if sw.mode == MODE_LOG_RHO:
        for c in range(3):
            for j in range(npt):
                out[0, w, p0 + j, c] = wide[c * npt + j]
    _log_variance(sigma2, data.s2_noise, p0, npt, wide2)
    for c in range(3):
        for j in range(npt):
            k = c * npt + j
            r = data.y[c, p0 + j] - wide[k]
            ll = -0.5 * (r * r / (sigma2 + data.s2_noise[c, p0 + j]) + wide2[k] + _LOG_2PI)
            wide[k] = ll if data.mask[c, p0 + j] else 0.0
    if sw.mode == MODE_POINTWISE:
        for c in range(3):
            for j in range(npt):
                out[0, w, p0 + j, c] = wide[c * npt + j]
    return _sum(wide, 3 * npt)


@njit(nogil=True, **_JIT)
def run_plan(sw, pts, smp, wk, data, eps, out, partial, block, n_blocks):
    """Evaluate walkers at points: tasks block, block + n_blocks, ... of a scene.

    A task is one walker on one tile of ``sw.tile`` points. The plan calls this from
    ``n_blocks`` threads at once (the GIL is released), each with its own ``block``.

    Parameters
    ----------
    sw : Switches
    pts : Points
    smp : Samples
    wk : Walkers
    data : Data
        Used by the likelihood modes only.
    eps : float
        ε of ``log(ρ + ε)``.
    out : numpy.ndarray
        (k, W, n, 3): ρ (k = 1), the components lambert, specular, diffraction (k = 3), the
        pointwise log-likelihood or ``log(ρ + ε)`` (k = 1); unused in ``MODE_LOGLIKE``.
    partial : numpy.ndarray
        (W, n_tiles): per-task log-likelihood sums (likelihood modes).
    block, n_blocks : int
        Which share of the tasks this call does.
    """
    n_points = pts.cos_d.size
    tile = sw.tile
    n_tiles = (n_points + tile - 1) // tile
    buf = (
        np.empty(3 * tile),  # specular φd means of the tile's rows
        np.empty(tile),  # D
        np.empty((3, tile)),  # F
        np.empty((3, tile)),  # Lambert lobe
        np.empty((3, tile)),  # specular lobe
        np.empty((3, tile)),  # diffraction lobe
        np.empty(max(3, wk.q.shape[1]) * tile),  # diffraction terms, log-likelihood terms
        np.empty(3 * tile),  # log s²
    )
    n_walkers = wk.alpha.size
    # Tile-major order: consecutive tasks share a tile, so its data stay in cache.
    for task in range(block, n_walkers * n_tiles, n_blocks):
        ti, w = task // n_walkers, task % n_walkers
        p0 = ti * tile
        partial[w, ti] = _task(
            sw, pts, smp, wk, data, eps, w, p0, min(tile, n_points - p0), out, buf
        )
