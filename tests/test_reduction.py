"""Reduction over φd (DESIGN §1.4) and raw subsamples, against oracles computed here."""

import math

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.io.merl import read_merl
from bayesbrdf.reduction import DEFAULT_EPS, reduce_table, subsample_raw

HALF_PI = math.pi / 2


def grid(convention="centre"):
    off = 0.5 if convention == "centre" else 0.0
    th = HALF_PI * ((np.arange(90) + off) / 90) ** 2
    td = (np.arange(90) + off) * HALF_PI / 90
    pd = (np.arange(180) + off) * math.pi / 180
    return th, td, pd


def horizon_ok(convention="centre"):
    th, td, pd = grid(convention)
    a = np.cos(th)[:, None, None] * np.cos(td)[None, :, None]
    b = np.sin(th)[:, None, None] * np.sin(td)[None, :, None] * np.cos(pd)[None, None, :]
    return (a - b > 0) & (a + b > 0)


def g(th, td):
    """A smooth positive function of (θh, θd) alone."""
    return 0.05 + 3.0 * np.exp(-((th / 0.2) ** 2)) * (1.0 + np.sin(td))


def table_from(values, mask, convention="centre"):
    return BRDFTable(values=np.where(mask, values, 0.0), mask=mask, convention=convention)


@pytest.fixture(scope="module")
def smooth_table():
    th, td, _ = grid()
    ok = np.broadcast_to(horizon_ok()[..., None], (90, 90, 180, 3))
    values = np.broadcast_to(g(th[:, None], td[None, :])[:, :, None, None], ok.shape)
    return table_from(values, ok)


def test_counts_on_horizon_cells_equal_bins_above_the_horizon(tmp_path):
    # a MERL file that "measures" every bin: the reader's horizon mask decides the counts
    path = tmp_path / "all.binary"
    path.write_bytes(np.array([90, 90, 180], "<i4").tobytes() + np.full(3 * 1458000, 1.0).tobytes())
    for convention in ("centre", "lower"):
        red = reduce_table(read_merl(path, convention=convention))
        expected = horizon_ok(convention).sum(axis=2)
        for c in range(3):
            np.testing.assert_array_equal(red.count[..., c], expected)
        np.testing.assert_array_equal(red.full, expected == 180)
        th, td, _ = grid(convention)
        below = (th[:, None] + td[None, :]) < HALF_PI - 1e-9
        assert np.all(red.full[below])  # θh + θd < π/2: every φd bin is measurable
        partial = ~red.full & (expected > 0)
        assert partial.any() and np.all(expected[partial] < 180)


def test_mean_of_a_function_of_theta_h_theta_d_is_that_function(smooth_table):
    red = reduce_table(smooth_table)
    th, td, _ = grid()
    expect = g(th[:, None], td[None, :])
    has = red.count[..., 0] > 0
    for c in range(3):
        np.testing.assert_allclose(red.mean[..., c][has], expect[has], rtol=1e-13)
        np.testing.assert_allclose(
            red.y[..., c][has], np.log(expect[has] + DEFAULT_EPS), rtol=1e-13, atol=1e-13
        )
        assert np.all(red.var[..., c] < 1e-25)
    np.testing.assert_array_equal(red.theta_h, th)
    np.testing.assert_array_equal(red.theta_d, td)
    np.testing.assert_array_equal(red.bins, smooth_table.mask)


def isotropic_noisy_table(sigma, seed=0):
    """ρ = g(θh, θd) exp(1.5 cos 2φd) e^{σz}: strong φd structure, symmetric under φd -> π - φd."""
    th, td, pd = grid()
    f = g(th[:, None, None], td[None, :, None]) * np.exp(1.5 * np.cos(2 * pd))[None, None, :]
    rng = np.random.default_rng(seed)
    values = f[..., None] * np.exp(sigma * rng.standard_normal((90, 90, 180, 3)))
    ok = np.broadcast_to(horizon_ok()[..., None], values.shape)
    return table_from(values, ok)


@pytest.mark.parametrize("sigma", [0.03, 0.2])
def test_mirror_bins_recover_the_noise_level(sigma):
    red = reduce_table(isotropic_noisy_table(sigma))
    np.testing.assert_allclose(red.noise_level, sigma, rtol=0.10)
    # the φd variance is dominated by the real φd structure, not by noise
    assert np.median(np.sqrt(red.var[red.valid])) > 3 * sigma
    # y's noise: σ_bin / sqrt(count)
    has = red.count > 0
    np.testing.assert_allclose(red.sigma_y[has], red.sigma_bin[has] / np.sqrt(red.count[has]))


def test_sigma_bin_is_the_shrunk_mirror_variance():
    table = isotropic_noisy_table(0.1, seed=4)
    red = reduce_table(table)
    logv = np.log(table.values + DEFAULT_EPS)
    for ih, jd in ((0, 0), (20, 40), (60, 20), (70, 25)):
        for c in range(3):
            pairs = [
                (logv[ih, jd, k, c] - logv[ih, jd, 179 - k, c]) ** 2 / 2
                for k in range(90)
                if table.mask[ih, jd, k, c] and table.mask[ih, jd, 179 - k, c]
            ]
            n = len(pairs)
            assert red.n_pairs[ih, jd, c] == n
            s2_cell = sum(pairs) / max(n, 1)
            pool = red.noise_level[c] ** 2
            expect = math.sqrt((n * s2_cell + 10 * pool) / (n + 10))
            assert math.isclose(red.sigma_bin[ih, jd, c], expect, rel_tol=1e-10)
    # the pool: mean of d²/2 over every pair of the valid cells, per channel
    d2 = np.zeros(3)
    n = np.zeros(3)
    m = table.mask
    for k in range(90):
        pair = m[:, :, k] & m[:, :, 179 - k] & red.valid
        d = np.where(pair, logv[:, :, k] - logv[:, :, 179 - k], 0.0)
        d2 += (d**2 / 2).sum(axis=(0, 1))
        n += pair.sum(axis=(0, 1))
    np.testing.assert_allclose(red.noise_level, np.sqrt(d2 / n), rtol=1e-12)


def test_pairing_is_k_with_179_minus_k():
    """Noise-free data symmetric under φd -> π - φd give exactly zero mirror noise."""
    th, td, pd = grid()
    f = g(th[:, None, None], td[None, :, None]) * (1 + np.cos(pd) ** 2)[None, None, :]
    values = np.broadcast_to(f[..., None], (90, 90, 180, 3))
    red = reduce_table(table_from(values, np.broadcast_to(horizon_ok()[..., None], values.shape)))
    assert np.all(red.noise_level < 1e-7)
    assert red.var[red.valid].max() > 1e-3


def test_empty_cells_and_channel_are_zero_not_nan(smooth_table):
    mask = smooth_table.mask.copy()
    mask[..., 2] = False  # blue: no valid sample at all
    mask[5, 5, :, 0] = False  # one empty cell in red
    red = reduce_table(table_from(smooth_table.values, mask))
    for arr in (red.mean, red.y, red.var, red.sigma_bin, red.sigma_y, red.noise_level):
        assert np.all(np.isfinite(arr))
    for arr in (red.mean, red.y, red.var, red.sigma_bin, red.sigma_y, red.count, red.n_pairs):
        assert np.all(arr[..., 2] == 0)
        assert arr[5, 5, 0] == 0
    assert not red.valid[..., 2].any() and not red.valid[5, 5, 0]
    assert red.noise_level[2] == 0.0
    assert math.isinf(red.settings["var_threshold"][2])


def test_masks(smooth_table):
    th, td, _ = grid()
    values = np.array(smooth_table.values)
    spikes = [(2, 3), (10, 20), (30, 30)]
    for ih, jd in spikes:
        values[ih, jd, 7, :] *= 1000.0
    table = table_from(values, smooth_table.mask)
    red = reduce_table(table, var_quantile=0.999)
    for ih, jd in spikes:
        assert not red.valid[ih, jd].any() and red.var[ih, jd, 0] > 0.01
    # θd cut: nothing at or beyond 80°; cells just below it stay
    assert not red.valid[:, np.degrees(td) >= 80.0].any()
    assert red.valid[0, 79].all()
    # count minimum
    counts = red.count[..., 0]
    assert not red.valid[counts < 4].any()
    red40 = reduce_table(table, min_count=40)
    assert not red40.valid[counts < 40].any() and red40.valid[(counts >= 40) & (td < 1.3)].any()
    # partial cells
    red_full = reduce_table(table, exclude_partial=True)
    assert not red_full.valid[~red_full.full].any()
    assert red.valid[~red.full].any()
    # the variance quantile keeps about that share of the eligible cells
    red90 = reduce_table(isotropic_noisy_table(0.1), var_quantile=0.9, theta_d_cut_deg=90.0)
    eligible = red90.count >= 4
    share = red90.valid[eligible].mean()
    assert 0.89 <= share <= 0.91
    s = red90.settings
    assert s["var_quantile"] == 0.9 and s["min_count"] == 4 and s["n0"] == 10
    assert len(s["var_threshold"]) == 3


def test_lower_convention_theta_d_cut_is_exact():
    th, td, _ = grid("lower")
    ok = np.broadcast_to(horizon_ok("lower")[..., None], (90, 90, 180, 3))
    values = np.broadcast_to(g(th[:, None], td[None, :])[:, :, None, None], ok.shape)
    red = reduce_table(table_from(values, ok, "lower"), var_quantile=1.0)
    # bin 80 starts at 80° exactly: excluded; bin 79 (79°) kept
    assert not red.valid[:, 80:].any() and red.valid[0, 79].all()


def test_bad_settings_and_bad_values(smooth_table):
    for kw in ({"eps": 0.0}, {"min_count": 0}, {"var_quantile": 0.0}, {"var_quantile": 1.5}):
        with pytest.raises(BadInput):
            reduce_table(smooth_table, **kw)
    values = np.array(smooth_table.values)
    values[0, 0, 0, 0] = -1.0
    with pytest.raises(BadInput, match="negative or non-finite"):
        reduce_table(BRDFTable(values=values, mask=smooth_table.mask))


def test_subsample_raw(smooth_table):
    th, td, pd = grid()
    mask = smooth_table.mask.copy()
    mask[..., 1] = False
    table = table_from(smooth_table.values, mask)
    n_candidates = int(mask.any(axis=-1).sum())
    s = subsample_raw(table, 0.01, seed=7)
    assert len(s.index) == round(0.01 * n_candidates)
    assert len({tuple(r) for r in s.index}) == len(s.index)  # without replacement
    ih, jd, kp = s.index.T
    np.testing.assert_array_equal(s.theta_h, th[ih])
    np.testing.assert_array_equal(s.theta_d, td[jd])
    np.testing.assert_array_equal(s.phi_d, pd[kp])
    np.testing.assert_array_equal(s.values, table.values[ih, jd, kp])
    np.testing.assert_array_equal(s.mask, mask[ih, jd, kp])
    assert s.mask.any(axis=1).all() and not s.mask[:, 1].any()
    # the exact geometry of every sampled bin is above the horizon
    a = np.cos(s.theta_h) * np.cos(s.theta_d)
    b = np.sin(s.theta_h) * np.sin(s.theta_d) * np.cos(s.phi_d)
    assert np.all(a - b > 0) and np.all(a + b > 0)
    again = subsample_raw(table, 0.01, seed=7)
    np.testing.assert_array_equal(again.index, s.index)
    other = subsample_raw(table, 0.01, seed=8)
    assert not np.array_equal(other.index, s.index)
    assert len(subsample_raw(table, 1.0, seed=0).index) == n_candidates
    with pytest.raises(BadInput):
        subsample_raw(table, 0.0, seed=0)
