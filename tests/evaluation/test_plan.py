"""Scenes and compiled plans against the readable reference, bayesbrdf.physics.lobes."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.evaluation.plan import (
    DirectionScene,
    RawScene,
    ReducedScene,
    compile_plan,
    get_num_threads,
    set_num_threads,
)
from bayesbrdf.io.merl import horizon_mask
from bayesbrdf.physics import lobes
from bayesbrdf.physics.geometry import half_diff_to_io
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.reduction import reduce_table, subsample_raw

# Tolerances: physics.ndf forms sin²θh as (1 − cos θh)(1 + cos θh), which loses relative
# precision ~2e-16/θh² near θh = 0 (the plan uses sin θh from the angle). On the MERL grid
# (θh >= 4.8e-5 rad) and α >= 1e-3 that moves D by < 5e-10, hence rtol 1e-9; the hard cases
# (θh = 1e-6 rad, α = 1e-4) need 1e-6. The plan's exp flushes results below ~1e-307 to 0
# (numpy keeps subnormals), hence ATOL.
RTOL = 1e-9
ATOL = 1e-300

# (model, options): every effect, Fresnel form, NDF, masking and spectral mode at least once.
VARIANTS = [
    ("lambert+ggx+diffraction", {}),
    ("lambert+beckmann+diffraction", {"masking": "separable"}),
    ("ggx+diffraction", {"channel_amplitudes": "free", "fresnel": "dielectric"}),
    ("lambert+ggx+diffraction-achromatic", {"fresnel": "none"}),
    ("lambert+ggx+diffraction-free", {"fresnel": "conductor"}),
    ("ggx+rayleigh-rice", {"fresnel": "conductor", "metal": "Au"}),
    ("lambert+rayleigh-rice", {"fresnel": "schlick"}),
    ("lambert+ggx+rayleigh-rice", {"fresnel": "dielectric", "spectral": "bands:9"}),
    ("ggx+rayleigh-rice", {"fresnel": "conductor", "metal": "Cu", "spectral": "bands:9"}),
    ("lambert+ggx+diffraction", {"spectral": "bands:9", "fresnel": "conductor", "metal": "Ag"}),
    ("beckmann+diffraction-free", {"spectral": "bands:41"}),
    ("lambert+ggx+diffraction-achromatic", {"spectral": "bands:9", "channel_amplitudes": "free"}),
    ("lambert+ggx+diffraction", {"free_wavelengths": True}),
    ("ggx+diffraction", {"free_wavelengths": True, "fresnel": "conductor", "metal": "Al"}),
    ("lambert", {}),
    ("ggx", {"fresnel": "none"}),
    ("diffraction", {}),
]


def _base(name: str) -> str:
    """``kd_R`` -> ``kd``; ``lambda_R_over_G`` stays."""
    if name.startswith("lambda_"):
        return name
    return name.rsplit("_", 1)[0] if name[-2:] in ("_R", "_G", "_B") else name


def _draw(name: str, rng: np.random.Generator) -> float:
    """A parameter value inside the default priors (DESIGN §6)."""
    base = _base(name)
    log_uniform = {"alpha": (1e-3, 1.0), "ks": (0.1, 10.0), "psd_A": (1e-3, 10.0)}
    log_uniform["psd_b"] = (0.1, 20.0)
    if base in log_uniform:
        lo, hi = log_uniform[base]
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    ranges = {
        "kd": (0.0, 1.0),
        "F0": (0.0, 1.0),
        "psd_c": (1.05, 6.0),
        "n": (0.05, 5.0),
        "k": (0.0, 10.0),
        "eta": (1.0, 3.0),
        "lambda_R_over_G": (1.1, 1.3),
        "lambda_B_over_G": (0.8, 0.9),
    }
    lo, hi = ranges[base]
    return float(rng.uniform(lo, hi))


def _params(spec: ModelSpec, n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{k: _draw(k, rng) for k in spec.parameter_names} for _ in range(n)]


def _theta(spec, params: list[dict]) -> np.ndarray:
    return np.array([[p[k] for k in spec.parameter_names] for p in params])


def _spec(model, options):
    return ModelSpec.parse(model, **options)


# ---- scenes -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def directions():
    rng = np.random.default_rng(3)
    n = 400
    th = rng.uniform(0, np.pi / 2, n)
    td = rng.uniform(0, np.pi / 2, n)
    pd = rng.uniform(0, 2 * np.pi, n)
    th[:3] = [0.0, 0.0, 1e-3]  # θh = 0 and near it
    td[:3] = [np.radians(89.9), 0.0, np.radians(89.9)]
    return th, td, pd


def _table(convention="centre", seed=4) -> BRDFTable:
    """Positive values; channel B misses 10 % of its bins, so channels' bin sets differ; a few
    cells keep every bin valid, also those below the horizon."""
    rng = np.random.default_rng(seed)
    mask = np.repeat(horizon_mask(convention)[..., None], 3, axis=-1).copy()
    mask[..., 2] &= rng.uniform(size=mask.shape[:3]) > 0.1
    mask[80:83, 40:43] = True
    values = np.where(mask, 0.05 + rng.uniform(size=mask.shape), 0.0)
    return BRDFTable(values=values, mask=mask, convention=convention)


@pytest.fixture(scope="module")
def reduced():
    return reduce_table(_table(), min_count=1, var_quantile=1.0, theta_d_cut_deg=90.0)


_SCENES = {}


def _scene(reduced, phi_mode="tabulated", K=4):
    """Scenes of the module's reduction, built once (their α tables are cached inside)."""
    key = (id(reduced), phi_mode, K)
    if key not in _SCENES:  # holding `reduced` keeps its id from being reused
        _SCENES[key] = (reduced, ReducedScene(reduced, phi_mode=phi_mode, K=K))
    return _SCENES[key][1]


def _reduced_oracle(spec, params, scene, points):
    """Mean of lobes.evaluate over each (cell, channel)'s valid φd bins, at some points."""
    red = scene.reduced
    th, td, pd = red.theta_h, red.theta_d, red.phi_d
    out = np.empty((len(points), 3))
    for row, p in enumerate(points):
        i, j = scene.cells[p]
        rho = lobes.evaluate(spec, params, th[i], td[j], pd)
        for c in range(3):
            b = red.bins[i, j, :, c]
            if not b.any():
                b = red.bins[i, j].any(axis=1)
            out[row, c] = rho[b, c].mean()
    return out


def test_reduced_scene_points_are_the_valid_cells(reduced):
    scene = _scene(reduced)
    assert np.array_equal(scene.cells, np.argwhere(reduced.valid.any(axis=2)))
    np.testing.assert_array_equal(scene.channel_mask, reduced.valid[tuple(scene.cells.T)])
    np.testing.assert_array_equal(scene.theta_h, reduced.theta_h[scene.cells[:, 0]])
    np.testing.assert_array_equal(scene.theta_d, reduced.theta_d[scene.cells[:, 1]])
    np.testing.assert_array_equal(scene.y, reduced.y[tuple(scene.cells.T)])
    assert scene.n_points == len(scene.cells)


@pytest.mark.parametrize(("model", "options"), VARIANTS[:12])
def test_all_bins_plan_is_the_mean_of_the_reference_over_valid_bins(reduced, model, options):
    spec = _spec(model, options)
    scene = _scene(reduced, phi_mode="all-bins")
    plan = compile_plan(spec, scene)
    params = _params(spec, 2, seed=5)
    rho = plan.evaluate(_theta(spec, params))
    rng = np.random.default_rng(6)
    # Random points, the partly measurable block and cells where channel B's bins differ.
    partial = np.flatnonzero((scene.cells[:, 0] >= 80) & (scene.cells[:, 0] < 83))[:4]
    points = np.concatenate([rng.choice(scene.n_points, 40, replace=False), partial])
    for w, p in enumerate(params):
        ref = _reduced_oracle(spec, p, scene, points)
        np.testing.assert_allclose(rho[w, points], ref, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize(
    ("ndf", "masking"), [("ggx", "height-correlated"), ("beckmann", "separable")]
)
def test_tabulated_phi_mean_is_within_1e4_of_all_bins_in_every_cell(reduced, ndf, masking):
    if ndf == "beckmann":  # its Λ needs erfc, which is scalar and slow: every 7th cell only
        i, j = np.indices(reduced.valid.shape[:2])
        reduced = replace(reduced, valid=reduced.valid & ((i + 2 * j) % 7 == 0)[..., None])
    spec = ModelSpec.parse(ndf, fresnel="none", masking=masking)
    exact = compile_plan(spec, _scene(reduced, phi_mode="all-bins"))
    table = compile_plan(spec, _scene(reduced, phi_mode="tabulated"))
    rng = np.random.default_rng(7)
    alpha = np.concatenate([[1e-4, 1.17e-4, 0.5, 1.0], np.exp(rng.uniform(np.log(1e-4), 0, 12))])
    theta = np.stack([alpha, np.ones_like(alpha)], axis=1)  # (alpha, ks)
    ref, got = exact.evaluate(theta), table.evaluate(theta)
    # ρ = D(θh) M(α): the ratio is M's. GGX's D never vanishes, so every cell is compared;
    # Beckmann's D underflows to 0 far from θh = 0 at small α, so there only cells with D > 0.
    seen = ref > 1e-280
    if ndf == "ggx":
        assert seen.all()
    assert seen[2:4].mean() > 0.5  # α = 0.5 and 1
    rel = np.abs(got[seen] / ref[seen] - 1.0)
    assert rel.max() <= 1e-4, f"max relative error {rel.max():.2e}"


def test_tabulated_outside_the_alpha_range_sums_all_bins(reduced):
    spec = ModelSpec.parse("lambert+ggx")
    exact = compile_plan(spec, _scene(reduced, phi_mode="all-bins"))
    table = compile_plan(spec, _scene(reduced, phi_mode="tabulated"))
    theta = _theta(spec, _params(spec, 2, seed=8))
    theta[:, spec.parameter_names.index("alpha")] = [5e-5, 2.5]
    np.testing.assert_allclose(table.evaluate(theta), exact.evaluate(theta), rtol=1e-13)


def test_quadrature_with_more_samples_than_bins_is_all_bins(reduced):
    spec = ModelSpec.parse("lambert+ggx+rayleigh-rice")
    theta = _theta(spec, _params(spec, 2, seed=9))
    exact = compile_plan(spec, _scene(reduced, phi_mode="all-bins")).evaluate(theta)
    quad = compile_plan(spec, _scene(reduced, phi_mode="quadrature", K=180)).evaluate(theta)
    np.testing.assert_allclose(quad, exact, rtol=1e-12)


def test_quadrature_samples_each_run_of_valid_bins_at_its_mean_phi(reduced):
    """K = 2 over a full cell: two runs of 90 bins, at their mean φd, weight ½ each."""
    spec = ModelSpec.parse("ggx", fresnel="none")
    scene = _scene(reduced, phi_mode="quadrature", K=2)
    plan = compile_plan(spec, scene)
    p = int(np.flatnonzero((scene.cells[:, 0] == 30) & (scene.cells[:, 1] == 20))[0])
    assert reduced.bins[30, 20, :, 0].all()
    theta = np.array([[0.2, 1.0]])
    phi = reduced.phi_d
    ref = 0.0
    for run in (phi[:90], phi[90:]):
        rho = lobes.evaluate(
            spec, {"alpha": 0.2, "ks": 1.0}, scene.theta_h[p], scene.theta_d[p], run.mean()
        )
        ref += 0.5 * rho[0]
    assert plan.evaluate(theta)[0, p, 0] == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize(("model", "options"), VARIANTS)
def test_direction_plan_matches_the_reference(directions, model, options):
    spec = _spec(model, options)
    plan = compile_plan(spec, DirectionScene(*directions))
    params = _params(spec, 3, seed=10)
    theta = _theta(spec, params)
    rho = plan.evaluate(theta)
    parts = plan.evaluate_components(theta)
    for w, p in enumerate(params):
        np.testing.assert_allclose(
            rho[w], lobes.evaluate(spec, p, *directions), rtol=RTOL, atol=ATOL
        )
        ref = lobes.evaluate_components(spec, p, *directions)
        assert set(parts) == set(ref)
        for name in ref:
            np.testing.assert_allclose(parts[name][w], ref[name], rtol=RTOL, atol=ATOL)


def test_direction_scene_from_vectors_matches_evaluate_directions():
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    rng = np.random.default_rng(11)
    th, td, pd = rng.uniform(0, 1.5, 200), rng.uniform(0, 1.5, 200), rng.uniform(0, 6, 200)
    wi, wo = half_diff_to_io(th, td, pd, phi_h=rng.uniform(0, 6, 200))
    up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    scene = DirectionScene.from_directions(wi[up], wo[up])
    p = _params(spec, 1, seed=12)[0]
    got = compile_plan(spec, scene).evaluate(_theta(spec, [p]))[0]
    np.testing.assert_allclose(
        got, lobes.evaluate_directions(spec, p, wi[up], wo[up]), rtol=RTOL, atol=ATOL
    )


def test_raw_scene_evaluates_each_bin_at_its_angles():
    sample = subsample_raw(_table(), 0.002, seed=13)
    scene = RawScene(sample)
    np.testing.assert_array_equal(scene.channel_mask, sample.mask)
    spec = ModelSpec.parse("lambert+beckmann+diffraction-free")
    p = _params(spec, 1, seed=14)[0]
    got = compile_plan(spec, scene).evaluate(_theta(spec, [p]))[0]
    ref = lobes.evaluate(spec, p, sample.theta_h, sample.theta_d, sample.phi_d)
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=ATOL)


# ---- pruning, likelihood, threads -------------------------------------------------------------


@pytest.mark.parametrize(
    ("effect", "zero"),
    [("lambert", ["kd_R", "kd_G", "kd_B"]), ("ggx", ["ks"]), ("diffraction", ["psd_A"])],
)
def test_a_pruned_plan_equals_the_full_plan_with_the_effect_at_zero(reduced, effect, zero):
    full_spec = ModelSpec.parse("lambert+ggx+diffraction")
    pruned_spec = full_spec.without(effect)
    scene = _scene(reduced)
    params = _params(full_spec, 3, seed=15)
    for p in params:
        p.update(dict.fromkeys(zero, 0.0))
    full = compile_plan(full_spec, scene).evaluate(_theta(full_spec, params))
    pruned = compile_plan(pruned_spec, scene).evaluate(_theta(pruned_spec, params))
    np.testing.assert_allclose(pruned, full, rtol=1e-15, atol=0)


def _numpy_loglike(rho, sigma0, y, s2, mask, eps):
    var = sigma0[:, None, None] ** 2 + s2
    ll = -0.5 * (y - np.log(rho + eps)) ** 2 / var - 0.5 * np.log(2 * np.pi * var)
    return np.where(mask, ll, 0.0)


def test_gaussian_loglike_and_pointwise_match_numpy(reduced):
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    scene = _scene(reduced)
    plan = compile_plan(spec, scene, eps=1e-3)
    theta = _theta(spec, _params(spec, 5, seed=16))
    rng = np.random.default_rng(17)
    y = np.log(plan.evaluate(theta[:1])[0] + 1e-3) + 0.05 * rng.standard_normal((scene.n_points, 3))
    # Noise variances both far below and above σ0² (both ways of taking log s²), some zeros.
    s2 = np.exp(rng.uniform(np.log(1e-8), np.log(1e-1), y.shape))
    s2[::7] = 0.0
    mask = scene.channel_mask & (rng.uniform(size=y.shape) > 0.1)
    sigma0 = np.array([0.02, 0.2, 1e-3, 0.05, 0.0])
    s2[~mask] = np.nan  # never read where masked
    # The oracle on the first four walkers; the last has σ0 = 0 with s2 = 0 at some unmasked
    # entries: outside the support.
    ref = _numpy_loglike(plan.evaluate(theta[:4]), sigma0[:4], y, np.nan_to_num(s2), mask, 1e-3)
    s2_ok = np.where(mask, s2, 1.0)
    got = plan.gaussian_loglike(theta, sigma0, y, s2, mask)
    np.testing.assert_allclose(got[:4], ref.sum(axis=(1, 2)), rtol=1e-12)
    assert got[4] == -np.inf
    pw = plan.gaussian_pointwise(theta, sigma0, y, s2_ok, mask)
    np.testing.assert_allclose(pw[:4], ref, rtol=1e-12, atol=1e-12)
    assert np.all(pw[:, ~mask] == 0.0)
    np.testing.assert_allclose(pw[:4].sum(axis=(1, 2)), got[:4], rtol=1e-12)
    data = plan.gaussian(y, s2, mask)
    np.testing.assert_array_equal(data.loglike(theta, sigma0), got)
    # One evaluation for both the likelihood and the dominance term's log(ρ + ε).
    ll, log_rho_t = data.loglike_and_log_rho(theta, sigma0)
    np.testing.assert_array_equal(ll, got)
    assert log_rho_t.shape == (3 * scene.n_points, 5) and log_rho_t.flags.c_contiguous
    want = np.log(plan.evaluate(theta[:4]) + 1e-3).reshape(4, -1).T
    np.testing.assert_allclose(log_rho_t[:, :4], want, rtol=1e-14, atol=1e-14)
    assert np.all(log_rho_t[:, 4] == 0.0)  # the walker outside the support


def test_walkers_outside_the_physical_ranges_get_minus_infinity(reduced):
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    scene = _scene(reduced)
    plan = compile_plan(spec, scene)
    theta = _theta(spec, _params(spec, 4, seed=18))
    names = spec.parameter_names
    theta[1, names.index("alpha")] = 0.0
    theta[2, names.index("F0_G")] = 1.5
    theta[3, names.index("kd_R")] = -0.1
    ll = plan.gaussian_loglike(theta, 0.05, scene.y, scene.s2_noise, scene.channel_mask)
    assert np.isfinite(ll[0]) and np.all(ll[1:] == -np.inf)
    with pytest.raises(BadInput, match="alpha"):
        plan.evaluate(theta[1:2])
    theta[0, 0] = np.nan
    with pytest.raises(BadInput, match="not finite"):
        plan.gaussian_loglike(theta, 0.05, scene.y, scene.s2_noise, scene.channel_mask)


def test_results_do_not_depend_on_the_number_of_threads(reduced):
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    scene = _scene(reduced, phi_mode="quadrature", K=4)
    plan = compile_plan(spec, scene)
    theta = _theta(spec, _params(spec, 7, seed=19))
    before = get_num_threads()
    try:
        set_num_threads(1)
        one = plan.gaussian_loglike(theta, 0.05, scene.y, scene.s2_noise, scene.channel_mask)
        set_num_threads(3)
        three = plan.gaussian_loglike(theta, 0.05, scene.y, scene.s2_noise, scene.channel_mask)
    finally:
        set_num_threads(before)
    np.testing.assert_array_equal(one, three)


# ---- hard cases -------------------------------------------------------------------------------

_HARD = {}


def _hard_plan(model, options):
    """One direction scene of extreme angles per model, compiled once."""
    key = (model, tuple(sorted(options.items())))
    if key not in _HARD:
        deg = np.radians
        th = np.array([0.0, 0.0, 1e-6, deg(0.01), deg(45), deg(89.9), deg(60), deg(1)])
        td = np.array(
            [0.0, deg(89.9), deg(89.9), deg(89.99), deg(44.9), deg(0.05), deg(29.9), deg(88)]
        )
        pd = np.array([0.0, 1.0, deg(90), 0.3, deg(179.9), deg(90), deg(0.1), 2.0])
        spec = _spec(model, options)
        _HARD[key] = (spec, compile_plan(spec, DirectionScene(th, td, pd)), (th, td, pd))
    return _HARD[key]


def _prior_value(name, u, rr):
    """Map u in [0, 1] onto the default prior range of DESIGN §6 (log scales where log)."""
    base = _base(name)
    log_ranges = {
        "alpha": (1e-4, 1.0),
        "ks": (1e-3, 100.0),
        "psd_A": (1e-6, 1e4),
        "psd_b": (0.01, 500.0),
    }
    if base in log_ranges:
        lo, hi = log_ranges[base]
        return float(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))))
    lo, hi = {
        "kd": (0.0, 1.0),
        "F0": (0.0, 1.0),
        "psd_c": (1.0 + 1e-9, 10.0) if rr else (0.05, 10.0),
        "n": (0.05, 5.0),
        "k": (0.0, 10.0),
        "eta": (1.0, 3.0),
        "lambda_R_over_G": (1.0, 1.4),
        "lambda_B_over_G": (0.7, 1.0),
    }[base]
    return float(lo + u * (hi - lo))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    variant=st.sampled_from(VARIANTS),
    u=st.lists(st.sampled_from([0.0, 1.0]) | st.floats(0.0, 1.0), min_size=20, max_size=20),
)
def test_no_nan_anywhere_over_the_prior_ranges(variant, u):
    spec, plan, angles = _hard_plan(*variant)
    rr = spec.diffraction == "rayleigh-rice"
    p = {k: _prior_value(k, u[i], rr) for i, k in enumerate(spec.parameter_names)}
    theta = _theta(spec, [p])
    rho = plan.evaluate(theta)[0]
    assert np.all(np.isfinite(rho)) and np.all(rho >= 0)
    np.testing.assert_allclose(rho, lobes.evaluate(spec, p, *angles), rtol=1e-6, atol=ATOL)
    y = np.zeros((plan.n_points, 3))
    ll = plan.gaussian_loglike(theta, 0.1, y, np.zeros_like(y), np.ones_like(y, dtype=bool))
    assert np.isfinite(ll[0])


_REDUCED_PLANS = {}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    phi_mode=st.sampled_from(["tabulated", "quadrature"]),
    u=st.lists(st.sampled_from([0.0, 1.0]) | st.floats(0.0, 1.0), min_size=11, max_size=11),
)
def test_no_nan_on_the_reduced_grid_over_the_prior_ranges(reduced, phi_mode, u):
    """θd up to 89.5°, θh from 0.003°, partly measurable cells, α down to 1e-4, b f ≫ 1."""
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    if phi_mode not in _REDUCED_PLANS:
        scene = _scene(reduced, phi_mode=phi_mode)
        _REDUCED_PLANS[phi_mode] = (scene, compile_plan(spec, scene))
    scene, plan = _REDUCED_PLANS[phi_mode]
    theta = _theta(
        spec, [{k: _prior_value(k, u[i], False) for i, k in enumerate(spec.parameter_names)}]
    )
    rho = plan.evaluate(theta)
    assert np.all(np.isfinite(rho)) and np.all(rho >= 0)
    ll = plan.gaussian_loglike(theta, 0.05, scene.y, scene.s2_noise, scene.channel_mask)
    assert np.isfinite(ll[0])


# ---- bad input and layering -------------------------------------------------------------------


def test_bad_input_is_refused_with_one_line(reduced, directions):
    scene = DirectionScene(*directions)
    with pytest.raises(BadInput, match="auto"):
        compile_plan(ModelSpec.parse("lambert+ggx+auto"), scene)
    spec = ModelSpec.parse("lambert")
    with pytest.raises(BadInput, match="eps"):
        compile_plan(spec, scene, eps=0.0)
    plan = compile_plan(spec, scene)
    with pytest.raises(BadInput, match="walkers"):
        plan.evaluate(np.ones((2, 4)))
    with pytest.raises(BadInput, match="phi_mode"):
        ReducedScene(reduced, phi_mode="exactish")
    with pytest.raises(BadInput, match="K"):
        ReducedScene(reduced, phi_mode="quadrature", K=0)
    with pytest.raises(BadInput, match="non-finite"):
        DirectionScene([0.1, np.nan], [0.1, 0.2], [0.0, 0.0])
    y = np.zeros((plan.n_points, 3))
    with pytest.raises(BadInput, match="mask"):
        plan.gaussian_loglike(np.full((1, 3), 0.5), 0.1, y, y, y)


def test_importing_the_plan_module_does_not_import_numba():
    code = "import sys, bayesbrdf.evaluation.plan; sys.exit('numba' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_channels_with_different_bin_sets_get_their_own_rows(reduced):
    scene = _scene(reduced)
    geo = scene._geometry
    differs = np.any(reduced.bins[..., 2] != reduced.bins[..., 0], axis=2)[tuple(scene.cells.T)]
    assert differs.any()
    rows_per_point = np.diff(geo.row_ptr)
    np.testing.assert_array_equal(rows_per_point, np.where(differs, 2, 1))
    assert np.all(geo.row_of[0] == geo.row_of[1])
    np.testing.assert_array_equal(geo.row_of[2] != geo.row_of[0], differs)


def test_a_forked_child_evaluates_with_its_own_threads(reduced):
    """The thread pool does not survive a fork; the child must not wait for it forever."""
    import multiprocessing

    spec = ModelSpec.parse("lambert+ggx")
    plan = compile_plan(spec, DirectionScene([0.1, 0.2], [0.3, 0.4], [0.5, 0.6]))
    theta = _theta(spec, _params(spec, 2, seed=20))
    before = get_num_threads()
    set_num_threads(2)
    try:
        expected = plan.evaluate(theta)  # the parent's pool now exists
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(1) as pool:
            got = pool.apply_async(plan.evaluate, (theta,)).get(timeout=60)
    finally:
        set_num_threads(before)
    np.testing.assert_array_equal(got, expected)
