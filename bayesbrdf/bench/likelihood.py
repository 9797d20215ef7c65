"""The likelihood benchmark (DESIGN §8); accuracy and peers are in bench_accuracy, bench_peers.

``bench_likelihood`` times the standard workload of DESIGN §8: 32 walkers, the reduced 90×90
MERL grid, 3 channels, ``lambert+ggx+diffraction`` with Schlick Fresnel at the effective
wavelengths, K = 4 φd samples per cell. ``ns_per_point`` is the median time of one vectorised
call of the model plus its Gaussian log-likelihood (log, residual, sum), divided by
32 × 8100 × 3; ``ns_per_point_default`` is the same for the default φd treatment (the exact
α-tabulated mean). ``ns_per_point_tabulated`` times ``lambert+tabulated+diffraction`` (the
tabulated NDF, DESIGN §2.7, with its default per-row Gauss rules) on the same data and
walkers, its coefficients the spline closest to the truth's GGX (jittered like the others), in
the same run as the GGX figures; ``tabulated_over_default`` is the ratio of the two default-mode
figures. The data are synthetic: the model evaluated with
:func:`bayesbrdf.physics.lobes.evaluate` on every MERL bin, with 1 % multiplicative noise,
reduced with :func:`bayesbrdf.reduction.reduce_table` (no θd cut and no variance mask, so that
almost every cell is a point).
"""

import os
import platform
import time

import numpy as np

from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.reduction import Reduced

__all__ = ["BENCH_MODEL", "BENCH_TRUTH", "TABULATED_MODEL", "bench_likelihood", "bench_reduced"]

#: The workload's model and the parameters of its synthetic data.
BENCH_MODEL = "lambert+ggx+diffraction"
#: The tabulated-NDF model timed beside it.
TABULATED_MODEL = "lambert+tabulated+diffraction"
BENCH_TRUTH = {
    "kd_R": 0.10,
    "kd_G": 0.08,
    "kd_B": 0.06,
    "alpha": 0.08,
    "ks": 1.0,
    "F0_R": 0.05,
    "F0_G": 0.04,
    "F0_B": 0.03,
    "psd_A": 0.5,
    "psd_b": 2.0,
    "psd_c": 2.5,
}
#: Cells × channels of the MERL grid that DESIGN §8 divides by (per walker).
_GRID_VALUES = 90 * 90 * 3


def bench_reduced(noise: float = 0.01, seed: int = 0) -> Reduced:
    """The benchmark's data: :data:`BENCH_TRUTH` on the MERL grid, noisy, reduced over φd."""
    from bayesbrdf.core.table import BRDFTable
    from bayesbrdf.io.merl import horizon_mask
    from bayesbrdf.physics.geometry import bin_angles
    from bayesbrdf.physics.lobes import evaluate
    from bayesbrdf.reduction import reduce_table

    spec = ModelSpec.parse(BENCH_MODEL)
    th, td, pd = bin_angles("centre")
    rho = evaluate(spec, BENCH_TRUTH, th[:, None, None], td[None, :, None], pd[None, None, :])
    rng = np.random.default_rng(seed)
    rho = rho * np.exp(noise * rng.standard_normal(rho.shape))
    mask = np.repeat(horizon_mask("centre")[..., None], 3, axis=-1)
    table = BRDFTable(
        values=np.where(mask, rho, 0.0),
        mask=mask,
        provenance={"kind": "synthetic", "preset": "bench-likelihood", "noise": noise},
    )
    return reduce_table(table, theta_d_cut_deg=90.0, var_quantile=1.0)


def _walkers(names: tuple[str, ...], n: int, rng: np.random.Generator) -> np.ndarray:
    """Parameter vectors of n walkers, ~2 % around the truth (inside the physical ranges)."""
    truth = np.array([BENCH_TRUTH[k] for k in names])
    theta = truth * np.exp(0.02 * rng.standard_normal((n, truth.size)))
    f0 = [i for i, k in enumerate(names) if k.startswith("F0")]
    theta[:, f0] = np.minimum(theta[:, f0], 1.0)
    return theta


def _tabulated_walkers(spec, theta, names, rng) -> np.ndarray:
    """Walkers of the tabulated model: the GGX walkers' other parameters, spline ~ truth's D."""
    from bayesbrdf.physics.ndf import ggx_d
    from bayesbrdf.physics.tabulated import spline_ndf

    coef = spline_ndf(spec.ndf_knots).fit(
        lambda th: np.log(ggx_d(np.cos(th), BENCH_TRUTH["alpha"]))
    )
    col = {k: i for i, k in enumerate(names)}
    out = np.empty((theta.shape[0], len(spec.parameter_names)))
    for j, name in enumerate(spec.parameter_names):
        if name in col:
            out[:, j] = theta[:, col[name]]
        elif name == "ndf_tau":
            out[:, j] = 1.0
        else:
            k = int(name[len("ndf_c") :]) - 1
            out[:, j] = coef[k] + 0.02 * rng.standard_normal(theta.shape[0])
    return out


def _timed(fn, repeats: int) -> dict:
    """Wall and CPU seconds of ``fn()``: medians over ``repeats`` calls after a warm-up call.

    CPU time counts every thread of the process; on a loaded machine, where the threads wait
    for a core, it shows the work done while the wall time shows the wait too.
    """
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {
        "median_s": float(np.median(wall)),
        "cpu_s": float(np.median(cpu)),
        "first_call_s": first,
    }


def _numpy_loglike(spec, scene, theta, sigma0, y, s2, mask, eps):
    """The same likelihood in plain numpy, vectorised over walkers (K-sample quadrature)."""
    from bayesbrdf.physics.fresnel import fresnel_schlick
    from bayesbrdf.physics.ndf import ggx_d, smith_g
    from bayesbrdf.physics.psd import psd_2015

    geo = scene._geometry
    cos_i, cos_o, wt = geo.quadrature  # (K, R); here one row per point
    col = {k: i for i, k in enumerate(spec.parameter_names)}

    def p(name):
        return theta[:, col[name], None]

    alpha = p("alpha")[..., None]  # (W, 1, 1)
    g = smith_g(cos_i[None], cos_o[None], alpha, ndf="ggx", masking=spec.masking)
    m = np.sum(wt * g / (4.0 * cos_i * cos_o), axis=1)  # (W, n)
    d = ggx_d(np.cos(scene.theta_h), p("alpha"))
    x = 2.0 * np.sin(scene.theta_h) * np.cos(scene.theta_d)
    rho = np.empty((theta.shape[0], scene.n_points, 3))
    for c, ch in enumerate("RGB"):
        f = fresnel_schlick(np.cos(scene.theta_d), p(f"F0_{ch}"))
        lam = spec.wavelengths[c]
        s = psd_2015(x / lam, p("psd_A"), p("psd_b"), p("psd_c"))
        rho[..., c] = p(f"kd_{ch}") / np.pi + p("ks") * f * d * m + s
    r = y - np.log(rho + eps)
    var = sigma0[:, None, None] ** 2 + s2
    ll = -0.5 * (r * r / var + np.log(2.0 * np.pi * var))
    return np.where(mask, ll, 0.0).sum(axis=(1, 2))


def bench_likelihood(
    *,
    walkers: int = 32,
    repeats: int = 30,
    seed: int = 0,
    K: int = 4,
    numpy_path: bool = True,
    tabulated: bool = True,
) -> dict:
    """Time the likelihood of the standard workload (DESIGN §8).

    Parameters
    ----------
    walkers : int
        Walkers per vectorised call (32 in the standard workload).
    repeats : int
        Timed calls per figure (after one warm-up call, which includes compilation).
    seed : int
        Seed of the data noise and of the walkers.
    K : int
        φd samples per cell of the quadrature workload.
    numpy_path : bool
        Also time a plain numpy version of the quadrature likelihood (and compare results).
    tabulated : bool
        Also time ``lambert+tabulated+diffraction`` (default φd mode) on the same workload.

    Returns
    -------
    dict
        ``ns_per_point`` (K-sample quadrature), ``ns_per_point_default`` (α-tabulated exact φd
        mean), ``ns_per_point_numpy`` (if timed) and ``max_abs_diff_vs_numpy``, all wall-clock
        medians; ``cpu_ns_per_point`` (CPU time of all threads, K samples); ``timings`` (seconds
        per call, warm-up call, set-up); the workload; the machine (CPUs, threads, load).
    """
    from bayesbrdf.evaluation.plan import ReducedScene, compile_plan, get_num_threads

    if walkers < 1 or repeats < 1 or K < 1:
        raise BadInput("walkers, repeats and K must be >= 1")
    spec = ModelSpec.parse(BENCH_MODEL)
    reduced = bench_reduced(seed=seed)
    rng = np.random.default_rng(seed + 1)
    theta = _walkers(spec.parameter_names, walkers, rng)
    sigma0 = 0.02 * np.exp(0.1 * rng.standard_normal(walkers))
    per_call = walkers * _GRID_VALUES
    timings = {}
    results = {}
    scenes = {}
    for label, phi_mode in (("quadrature", "quadrature"), ("default", "tabulated")):
        t0 = time.perf_counter()
        scene = ReducedScene(reduced, phi_mode=phi_mode, K=K)
        plan = compile_plan(spec, scene, eps=reduced.eps)
        setup = time.perf_counter() - t0
        data = plan.gaussian(scene.y, scene.s2_noise, scene.channel_mask)
        timings[label] = _timed(lambda data=data: data.loglike(theta, sigma0), repeats)
        timings[label]["setup_s"] = setup
        results[label] = data.loglike(theta, sigma0)
        scenes[label] = scene
    n_points = scenes["default"].n_points
    out = {
        "workload": {
            "model": BENCH_MODEL,
            "fresnel": spec.fresnel,
            "spectral": spec.spectral,
            "walkers": walkers,
            "n_points": n_points,
            "grid_cells": 8100,
            "channels": 3,
            "K": K,
        },
        "ns_per_point": timings["quadrature"]["median_s"] / per_call * 1e9,
        "ns_per_point_default": timings["default"]["median_s"] / per_call * 1e9,
        "cpu_ns_per_point": timings["quadrature"]["cpu_s"] / per_call * 1e9,
        "timings": timings,
        "repeats": repeats,
        "machine": {
            "cpu_count": os.cpu_count(),
            "threads": get_num_threads(),
            "load_average": os.getloadavg()[0],
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "numba": _version("numba"),
            "numpy": np.__version__,
        },
    }
    if tabulated:
        t_spec = ModelSpec.parse(TABULATED_MODEL)
        t_theta = _tabulated_walkers(t_spec, theta, spec.parameter_names, rng)
        t0 = time.perf_counter()
        scene = ReducedScene(reduced)
        plan = compile_plan(t_spec, scene, eps=reduced.eps)
        setup = time.perf_counter() - t0
        data = plan.gaussian(scene.y, scene.s2_noise, scene.channel_mask)
        timings["tabulated"] = _timed(lambda: data.loglike(t_theta, sigma0), repeats)
        timings["tabulated"]["setup_s"] = setup
        out["ns_per_point_tabulated"] = timings["tabulated"]["median_s"] / per_call * 1e9
        out["tabulated_over_default"] = out["ns_per_point_tabulated"] / out["ns_per_point_default"]
        out["workload"]["tabulated_model"] = TABULATED_MODEL
    if numpy_path:
        scene = scenes["quadrature"]
        args = (theta, sigma0, scene.y, scene.s2_noise, scene.channel_mask, reduced.eps)
        n_rep = max(1, min(repeats, 5))
        timings["numpy"] = _timed(lambda: _numpy_loglike(spec, scene, *args), n_rep)
        timings["numpy"]["repeats"] = n_rep
        ref = _numpy_loglike(spec, scene, *args)
        out["ns_per_point_numpy"] = timings["numpy"]["median_s"] / per_call * 1e9
        out["max_abs_diff_vs_numpy"] = float(np.max(np.abs(results["quadrature"] - ref)))
    return out


def _version(module: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(module)
    except PackageNotFoundError:
        return "?"
