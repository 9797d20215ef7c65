"""The derivative test (DESIGN §5) against truths computed here.

Synthetic materials are built with the reference lobe evaluator at the MERL bin angles, with
multiplicative log-normal noise exp(S z − S²/2) per bin. The "truth" of the prior tests is
the noiseless model's own N against the noiseless specular lobe's own N (both through the
data's stencil and masks); the prior under test uses the N_S the module estimates from the
noisy data.
"""

import math
import time

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.dettest import derivatives as dt
from bayesbrdf.dettest import priors, specular, stencil
from bayesbrdf.physics.geometry import bin_angles, both_above_horizon
from bayesbrdf.physics.lobes import evaluate_components
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.physics.ndf import ggx_d, smith_g
from bayesbrdf.reduction import reduce_table

TH, TD, PD = bin_angles("centre")
TH3, TD3, PD3 = TH[:, None, None], TD[None, :, None], PD[None, None, :]
ABOVE = both_above_horizon(TH3, TD3, PD3)
SHAPE = (90, 90, 180, 3)
WAVELENGTHS = np.array([0.645, 0.526, 0.444])


def rgb(name, values):
    return {f"{name}_{c}": float(v) for c, v in zip("RGB", values, strict=True)}


#: The `synthetic:metal-diffraction` preset's parameters (strong diffraction lobe).
METAL_DIFFRACTION = {
    **rgb("kd", (0.02, 0.015, 0.01)),
    "alpha": 0.08,
    "ks": 1.0,
    **rgb("F0", (0.9, 0.7, 0.5)),
    "psd_A": 5.0,
    "psd_b": 2.0,
    "psd_c": 2.5,
}
#: A weaker lobe: fewer diffraction-shaped cells, more of them near the decision boundary.
WEAK_DIFFRACTION = {
    **rgb("kd", (0.09, 0.06, 0.03)),
    "alpha": 0.08,
    "ks": 1.0,
    **rgb("F0", (0.9, 0.8, 0.6)),
    "psd_A": 2.0,
    "psd_b": 3.0,
    "psd_c": 2.0,
}
#: `synthetic:metal-no-diffraction`: Lambert + GGX only.
METAL_NO_DIFFRACTION = {**rgb("kd", (0.02, 0.015, 0.01)), "alpha": 0.1, "ks": 1.0}
METAL_NO_DIFFRACTION.update(rgb("F0", (0.9, 0.7, 0.5)))


def table(values, mask=None, convention="centre"):
    values = np.broadcast_to(values, SHAPE)
    if mask is None:
        mask = np.broadcast_to(ABOVE[..., None], SHAPE)
    mask = np.array(mask, dtype=bool)
    return BRDFTable(values=np.where(mask, values, 0.0), mask=mask, convention=convention)


def noisy(rho, level, seed):
    z = np.random.default_rng(seed).standard_normal(rho.shape)
    return rho * np.exp(level * z - 0.5 * level * level)


def components(model, params, convention="centre"):
    th, td, pd = bin_angles(convention)
    spec = ModelSpec.parse(model)
    return evaluate_components(spec, params, th[:, None, None], td[None, :, None], pd)


def auc(score, label):
    """ROC AUC by Mann-Whitney: P(score of a positive > score of a negative), ties ½."""
    pos, neg = np.sort(score[label]), np.sort(score[~label])
    below = np.searchsorted(neg, pos, side="left")
    equal = np.searchsorted(neg, pos, side="right") - below
    return float((below + 0.5 * equal).sum() / (pos.size * neg.size))


def interior(valid):
    """Valid cells whose four neighbours are valid too (central differences, away from masks)."""
    ok = valid.copy()
    ok[1:-1] &= valid[:-2] & valid[2:]
    ok[:, 1:-1] &= valid[:, :-2] & valid[:, 2:]
    ok[0] = ok[-1] = False
    ok[:, 0] = ok[:, -1] = False
    return ok


@pytest.fixture(scope="module")
def metal():
    """Noiseless lobes of the diffraction metal."""
    return components("lambert+ggx+diffraction", METAL_DIFFRACTION)


@pytest.fixture(scope="module")
def weak():
    return components("lambert+ggx+diffraction", WEAK_DIFFRACTION)


# ---- N: invariances and finite-difference accuracy ---------------------------------------------


def test_auc_helper_against_pairs():
    rng = np.random.default_rng(0)
    score = rng.integers(0, 5, 40).astype(float)
    label = rng.random(40) < 0.4
    pairs = [1.0 if p > n else 0.5 if p == n else 0.0 for p in score[label] for n in score[~label]]
    assert auc(score, label) == pytest.approx(np.mean(pairs))


def test_n_is_unchanged_by_scaling_rho(metal):
    rho = metal["lambert"] + metal["specular"] + metal["diffraction"]
    # eps far below every value: y = log(mean) to rounding, so scaling only shifts y.
    a = dt.compute_dettest(reduce_table(table(rho), eps=1e-300))
    b = dt.compute_dettest(reduce_table(table(37.5 * rho), eps=1e-300))
    assert a.valid.sum() > 10000
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(b.N, a.N, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.N_S, a.N_S, rtol=0, atol=1e-6)


def test_function_of_f_alone_gives_n_near_zero():
    # ρ = S(f_c), f_c = 2 sin θh cos θd / λ_c: one PSD seen at three wavelengths.
    x = 2.0 * np.sin(TH)[:, None] * np.cos(TD)[None, :]
    f = x[..., None] / WAVELENGTHS
    rho = 3.0 * (1.0 + (2.0 * f) ** 2) ** (-1.75)
    r = dt.compute_dettest(reduce_table(table(rho[:, :, None, :]), eps=1e-300))
    away = interior(r.valid)
    assert away.sum() > 10000
    n = np.abs(r.N[away])
    assert np.median(n) <= 1e-3
    assert n.max() <= 1e-2


def test_function_of_theta_h_alone_gives_n_equal_delta():
    rho = 0.02 + np.exp(-(np.tan(TH) ** 2) / 0.05) / np.cos(TH) ** 4  # decreasing in θh
    rho = np.broadcast_to(rho[:, None, None, None], SHAPE)
    r = dt.compute_dettest(reduce_table(table(rho), eps=1e-300))
    away = interior(r.valid)
    assert away.sum() > 10000
    delta = np.broadcast_to(r.delta[..., None], r.N.shape)
    err = np.abs(np.abs(r.N) - delta)[away]
    assert np.median(err) <= 1e-3
    assert err.max() <= 1e-2
    # The sign follows ρ_h (< 0 here) where Δ is not negligible.
    assert np.all(r.N[away & (delta > 0.05)] < 0)


def test_delta_is_the_sine_of_the_angle_between_theta_h_and_grad_f():
    # ∇f ∝ (cos θh cos θd, −sin θh sin θd); Δ = |e_h × ∇f| / |∇f|.
    th, td = np.meshgrid(TH, TD, indexing="ij")
    grad_f = np.stack([np.cos(th) * np.cos(td), -np.sin(th) * np.sin(td)], axis=-1)
    e_h = np.array([1.0, 0.0])
    cross = np.abs(e_h[0] * grad_f[..., 1] - e_h[1] * grad_f[..., 0])
    expected = cross / np.linalg.norm(grad_f, axis=-1)
    np.testing.assert_allclose(stencil.discriminability(TH, TD), expected, atol=1e-12)


def test_n_matches_the_analytic_gradient():
    # log ρ = a θh² + b θh θd + c sin θd: exact gradient known, N from its definition.
    a, b, c = -3.0, 1.5, 0.7
    th, td = np.meshgrid(TH, TD, indexing="ij")
    log_rho = a * th**2 + b * th * td + c * np.sin(td)
    g_h = 2 * a * th + b * td
    g_d = b * th + c * np.cos(td)
    t_h, t_d = np.sin(th) * np.sin(td), np.cos(th) * np.cos(td)
    exact = (g_h * t_h + g_d * t_d) / (np.hypot(g_h, g_d) * np.hypot(t_h, t_d))
    rho = np.broadcast_to(np.exp(log_rho)[:, :, None, None], SHAPE)
    r = dt.compute_dettest(reduce_table(table(rho), eps=1e-300))
    away = interior(r.valid)
    err = np.abs(r.N - exact[..., None])[away]
    assert away.sum() > 10000
    assert np.median(err) <= 1e-3
    assert err.max() <= 1e-2


def test_stencil_is_exact_for_quadratics_in_u_and_theta_d_even_next_to_masks():
    u = np.sqrt(TH / (math.pi / 2))
    uu, dd = np.meshgrid(u, TD, indexing="ij")
    y = (2.0 * uu**2 - 0.5 * uu + 0.3 * dd**2 + dd)[..., None] * np.ones(3)
    usable = np.ones((90, 90, 3), dtype=bool)
    usable[40, 30] = usable[10:12, 50] = False  # holes force one-sided stencils
    usable[:, 85:] = False
    s = stencil.build_stencil(TH, TD, usable)
    g_h, g_d = s.gradient(y)
    exact_h = (4.0 * uu - 0.5) / (math.pi * uu)  # dy/du / (π u)
    exact_d = 0.6 * dd + 1.0
    v = s.valid
    assert v[41, 30].all() and v[39, 30].all()  # neighbours of a hole keep a stencil
    assert not v[40, 30].any() and not v[:, 85:].any()
    np.testing.assert_allclose(g_h[v], np.broadcast_to(exact_h[..., None], v.shape)[v], rtol=1e-8)
    np.testing.assert_allclose(g_d[v], np.broadcast_to(exact_d[..., None], v.shape)[v], rtol=1e-8)


def test_stencil_applies_to_batches_and_reproduces_the_data_n(metal):
    rho = metal["lambert"] + metal["specular"] + metal["diffraction"]
    red = reduce_table(table(noisy(rho, 0.01, 3)))
    r = dt.compute_dettest(red)
    y = np.where(red.valid, red.y, 0.0)
    batch = r.stencil(np.stack([y, y + 2.0, 3.0 * y]))
    assert batch.shape == (3, 90, 90, 3)
    np.testing.assert_allclose(batch[0], r.N, atol=1e-12)
    np.testing.assert_allclose(batch[1], r.N, atol=1e-9)  # a constant does not turn ∇
    assert np.all(batch[:, ~r.valid] == 0.0)
    bad = y.copy()
    bad[r.valid] = np.inf
    with pytest.raises(ValueError, match="not finite"):
        r.stencil(bad)


# ---- the specular reference --------------------------------------------------------------------


def test_ggx_phi_means_match_the_physics_module():
    ih, jd = np.array([3, 20, 45, 70, 88]), np.array([2, 40, 10, 12, 1])
    bins = ABOVE[ih, jd].copy()
    bins[1, ::7] = False  # a cell with missing bins
    alphas = (0.003, 0.08, 0.5)
    got = specular._ggx_phi_mean(TH[ih], TD[jd], PD, bins, alphas)
    for k, alpha in enumerate(alphas):
        a = np.cos(TH[ih])[:, None] * np.cos(TD[jd])[:, None]
        b = np.sin(TH[ih])[:, None] * np.sin(TD[jd])[:, None] * np.cos(PD)
        ci, co = a - b, a + b
        ok = bins & (ci > 0) & (co > 0)
        ci, co = np.where(ok, ci, 1.0), np.where(ok, co, 1.0)
        lobe = ggx_d(np.cos(TH[ih]), alpha)[:, None] * smith_g(ci, co, alpha) / (4 * ci * co)
        expected = np.where(ok, lobe, 0.0).sum(1) / ok.sum(1)
        np.testing.assert_allclose(got[k], expected, rtol=1e-12)


@pytest.mark.parametrize("missing", [False, True])
def test_reference_fit_recovers_the_generating_lobes(metal, missing):
    rho = metal["lambert"] + metal["specular"] + metal["diffraction"]
    mask = np.broadcast_to(ABOVE[..., None], SHAPE).copy()
    if missing:  # 5 % of the bins unmeasured: the exact per-cell means must be used
        mask &= np.random.default_rng(5).random(SHAPE) > 0.05
    red = reduce_table(table(rho, mask))
    r = dt.compute_dettest(red)
    fit = r.reference
    # α is well determined; F0 and ks trade off against the gridded (β, c) of the f-only term
    # at large θd, which is why they are not checked.
    assert fit.alpha == pytest.approx(METAL_DIFFRACTION["alpha"], rel=0.05)
    assert np.all(fit.f_amplitude > 0) and np.all(fit.rms < 0.1)
    # Its N_S is the true specular lobe's N, through the data's stencil.
    n_true = r.stencil(reduce_table(table(metal["specular"], mask)).y)
    strong = r.valid & (np.abs(n_true) > 0.05)
    assert np.median(np.abs(r.N_S - n_true)[strong]) < 0.01


# ---- the prior ---------------------------------------------------------------------------------


def test_ratio_prior_is_the_normal_likelihood_ratio():
    rng = np.random.default_rng(1)
    n, n_s = rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500)
    sigma = rng.uniform(0.05, 0.5, 500)

    def pdf(x, mu, s):
        return np.exp(-0.5 * ((x - mu) / s) ** 2) / (s * math.sqrt(2 * math.pi))

    expected = pdf(n, 0.0, sigma) / (pdf(n, 0.0, sigma) + pdf(n, n_s, sigma))
    expected = np.clip(expected, 1e-3, 1 - 1e-3)
    np.testing.assert_allclose(priors.ratio_prior(n, n_s, sigma), expected, rtol=1e-9, atol=1e-12)
    # π = ½ where N_S = 0 and on the boundary N = N_S / 2; clipped; no warnings at σ = 0.
    assert np.all(priors.ratio_prior(n, 0.0, sigma) == 0.5)
    np.testing.assert_allclose(priors.ratio_prior(n_s / 2, n_s, sigma), 0.5)
    extreme = priors.ratio_prior(np.array([0.0, 1.0]), 1.0, 0.0, pi_min=1e-3)
    np.testing.assert_array_equal(extreme, [1 - 1e-3, 1e-3])


def test_threshold_prior_is_the_hard_rule():
    pi = priors.threshold_prior(np.array([-0.02, -0.005, 0.0, 0.009, 0.5]), 0.01, pi_min=0.01)
    np.testing.assert_array_equal(pi, [0.01, 0.99, 0.99, 0.99, 0.01])


@pytest.mark.parametrize(
    ("params", "level", "min_auc", "check_calibration"),
    [
        (METAL_DIFFRACTION, 0.01, 0.90, True),
        (METAL_DIFFRACTION, 0.03, 0.85, True),
        (WEAK_DIFFRACTION, 0.01, 0.90, False),
        (WEAK_DIFFRACTION, 0.03, 0.85, False),
    ],
    ids=["metal-1%", "metal-3%", "weak-1%", "weak-3%"],
)
def test_prior_separates_diffraction_shaped_cells(
    metal, weak, params, level, min_auc, check_calibration
):
    lobes = metal if params is METAL_DIFFRACTION else weak
    rho = lobes["lambert"] + lobes["specular"] + lobes["diffraction"]
    r = dt.compute_dettest(reduce_table(table(noisy(rho, level, seed=11))))
    n_model = r.stencil(reduce_table(table(rho)).y)
    n_spec = r.stencil(reduce_table(table(lobes["specular"])).y)
    truth = np.abs(n_model) < np.abs(n_spec) / 2
    informative = r.valid & (np.abs(n_spec) > 4 * r.sigma)
    for c in range(3):
        sel = informative[..., c]
        p, t = r.prior[..., c][sel], truth[..., c][sel]
        assert sel.sum() > 1000 and 50 < t.sum() < t.size - 50
        assert auc(p, t) >= min_auc, f"channel {'RGB'[c]}"
        if check_calibration:
            # Bins of π of width 0.1 holding at least 30 cells (the prior is nearly binary
            # here: the end bins hold ~95 % of the cells).
            k = np.minimum((p * 10).astype(int), 9)
            checked = 0
            for b in range(10):
                in_bin = k == b
                if in_bin.sum() >= 30:
                    checked += 1
                    assert abs(t[in_bin].mean() - p[in_bin].mean()) <= 0.15, (c, b)
            assert checked >= 2


def test_auto_includes_diffraction_only_with_a_diffraction_lobe(metal):
    with_lobe = dt.compute_dettest(reduce_table(table(noisy(sum(metal.values()), 0.02, 101))))
    no = components("lambert+ggx", METAL_NO_DIFFRACTION)
    without = dt.compute_dettest(reduce_table(table(noisy(sum(no.values()), 0.01, 103))))
    assert dt.n_diffraction_cells(with_lobe) >= 237 and dt.auto_includes_diffraction(with_lobe)
    assert dt.n_diffraction_cells(without) < 237
    assert not dt.auto_includes_diffraction(without)
    # The count: (θh, θd) cells with π > 0.9 in a valid channel and Δ > 0.5 (DESIGN §4, chosen
    # by bench.inclusion's ROC).
    assert (dt.AUTO_MIN_CELLS, dt.AUTO_MIN_PRIOR, dt.AUTO_MIN_DELTA) == (237, 0.9, 0.5)
    strong = (with_lobe.valid & (with_lobe.prior > 0.9)).any(-1) & (with_lobe.delta > 0.5)
    assert with_lobe.n_diffraction_cells == strong.sum()


# ---- noise -------------------------------------------------------------------------------------


def test_sigma_n_shrinks_with_the_noise_and_matches_the_scatter(metal):
    rho = sum(metal.values())
    clean = reduce_table(table(rho))
    medians = []
    for level in (0.03, 0.01, 0.003):
        r = dt.compute_dettest(reduce_table(table(noisy(rho, level, seed=7))))
        sel = r.valid & (r.sigma_N < 0.05)
        medians.append(np.median(r.sigma_N[r.valid]))
        # The scatter of N around the noiseless N is what σ_N says (linear regime).
        z = ((r.N - r.stencil(clean.y)) / np.where(sel, r.sigma_N, 1.0))[sel]
        assert 0.6 <= z.std() <= 1.3, level
    assert medians[0] > medians[1] > medians[2] > 0
    assert 2.0 <= medians[0] / medians[1] <= 4.5


def test_pure_noise_keeps_the_prior_near_one_half():
    rho = noisy(np.full(SHAPE, 0.2), 0.05, seed=3)
    red = reduce_table(table(rho))
    r = dt.compute_dettest(red)
    tested = red.valid
    assert abs(r.prior[tested].mean() - 0.5) < 0.05
    assert (r.prior[tested] > 0.9).mean() < 0.02
    assert dt.n_diffraction_cells(r) < dt.AUTO_MIN_CELLS


# ---- hard cases --------------------------------------------------------------------------------


def _assert_finite(r):
    for name in dt.MAP_ARRAYS:
        assert np.isfinite(getattr(r, name)).all(), name
    assert np.all(r.N[~r.valid] == 0.0) and np.all(r.prior[~r.valid] == 0.5)
    assert np.all(np.abs(r.N) <= 1.0) and np.all((r.prior >= 0) & (r.prior <= 1))


def test_theta_h_zero_row_lower_convention():
    lobes = components("lambert+ggx+diffraction", METAL_DIFFRACTION, convention="lower")
    th, td, pd = bin_angles("lower")
    above = both_above_horizon(th[:, None, None], td[None, :, None], pd)
    mask = np.broadcast_to(above[..., None], SHAPE)
    red = reduce_table(table(noisy(sum(lobes.values()), 0.01, 2), mask, "lower"))
    assert red.theta_h[0] == 0.0
    r = dt.compute_dettest(red)
    _assert_finite(r)
    assert not r.valid[0].any() and r.valid[1:].any()


def test_theta_d_cut_and_partial_cells(metal):
    red = reduce_table(table(sum(metal.values())), theta_d_cut_deg=60.0)
    r = dt.compute_dettest(red)
    _assert_finite(r)
    deg = np.degrees(TD)
    assert not r.valid[:, deg >= 60.0].any()
    last = np.flatnonzero(deg < 60.0)[-1]
    assert r.valid[10:40, last].all()  # one-sided θd stencil at the cut
    partial = ~red.full
    assert not r.valid[partial].any()


def test_all_masked_channel_and_empty_results(metal):
    mask = np.broadcast_to(ABOVE[..., None], SHAPE).copy()
    mask[..., 1] = False
    r = dt.compute_dettest(reduce_table(table(sum(metal.values()), mask)))
    _assert_finite(r)
    assert not r.valid[..., 1].any() and r.valid[..., 0].any()
    j = r.to_json()
    assert j["channels"]["G"] == {
        "diffraction_fraction": None,
        "discriminable_fraction": None,
        "n_valid": 0,
        "n_discriminable": 0,
        "mean_prior": None,
    }
    assert j["channel_agreement"] is None
    assert j["diffraction_fraction"] == pytest.approx(
        np.mean([j["channels"][c]["diffraction_fraction"] for c in "RB"])
    )


@pytest.mark.parametrize("value", [0.3, 0.0])
def test_flat_material_has_no_valid_cell(value):
    r = dt.compute_dettest(reduce_table(table(np.full(SHAPE, value))))
    _assert_finite(r)
    assert not r.valid.any()
    j = r.to_json()
    assert j["diffraction_fraction"] is None and j["mean_prior"] is None
    assert j["n_diffraction_cells"] == 0 and not j["auto_includes_diffraction"]


def test_bad_settings_are_refused(metal):
    red = reduce_table(table(sum(metal.values())))
    for kwargs in (
        {"threshold": 0.0},
        {"threshold": float("nan")},
        {"prior": "hard"},
        {"min_discriminability": -0.1},
        {"tau": -1.0},
        {"pi_min": 0.5},
    ):
        with pytest.raises(BadInput):
            dt.compute_dettest(red, **kwargs)


# ---- the result object -------------------------------------------------------------------------


def test_fractions_json_and_map(metal, tmp_path):
    r = dt.compute_dettest(reduce_table(table(noisy(sum(metal.values()), 0.01, 4))), name="metal")
    j = r.to_json()
    for key in (
        "threshold",
        "channels",
        "diffraction_fraction",
        "discriminable_fraction",
        "mean_prior",
        "channel_agreement",
        "n_diffraction_cells",
    ):
        assert key in j
    below = r.valid & (np.abs(r.N) < 0.01)
    disc = r.valid & (r.delta >= 0.1)[..., None]
    for c, ch in enumerate("RGB"):
        v = j["channels"][ch]
        assert v["n_valid"] == r.valid[..., c].sum()
        assert v["diffraction_fraction"] == pytest.approx(below[..., c].sum() / v["n_valid"])
        assert v["discriminable_fraction"] == pytest.approx(
            (below & disc)[..., c].sum() / disc[..., c].sum()
        )
    all_valid = r.valid.all(-1)
    agree = below.all(-1) | ~(np.abs(r.N) < 0.01).any(-1)
    assert j["channel_agreement"] == pytest.approx(agree[all_valid].mean())
    assert j["mean_prior"] == pytest.approx(r.prior[r.valid].mean())

    path = tmp_path / "map.npz"
    r.save_map(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.npz"]
    with np.load(path) as z:
        assert sorted(z.files) == sorted(dt.MAP_ARRAYS)
        shapes = {k: z[k].shape for k in z.files}
        np.testing.assert_array_equal(z["N"], r.N)
        assert z["valid"].dtype == bool
    assert shapes == {
        "theta_h": (90,),
        "theta_d": (90,),
        "N": (90, 90, 3),
        "sigma_N": (90, 90, 3),
        "delta": (90, 90),
        "prior": (90, 90, 3),
        "N_S": (90, 90, 3),
        "valid": (90, 90, 3),
    }


def test_the_test_is_fast_after_reading(metal):
    red = reduce_table(table(noisy(sum(metal.values()), 0.01, 8)))
    dt.compute_dettest(red)  # builds the in-memory GGX tables
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        dt.compute_dettest(red)
        times.append(time.perf_counter() - t0)
    # ~0.25 s on an idle machine; a generous bound that still catches a slow path.
    assert np.median(times) < 3.0
