"""Nested R-hat against simulated chains, and the arviz/emcee diagnostics wrappers."""

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.inference.diagnostics import (
    convergence,
    ess_bulk,
    ess_tail,
    integrated_time,
    nested_rhat,
    nested_rhat_params,
    rhat,
)


def _reference_nested_rhat(draws, superchain):
    """Margossian et al. (2024), written out with loops, straight from the definitions."""
    groups = [draws[superchain == k] for k in np.unique(superchain)]
    k_n, m_n, n_n = len(groups), groups[0].shape[0], draws.shape[1]
    super_means, within = [], []
    for g in groups:
        chain_means = [sum(chain) / n_n for chain in g]
        super_mean = sum(chain_means) / m_n
        b_k = sum((c - super_mean) ** 2 for c in chain_means) / (m_n - 1) if m_n > 1 else 0.0
        w_k = 0.0
        if n_n > 1:
            w_k = (
                sum(
                    sum((v - cm) ** 2 for v in chain) / (n_n - 1)
                    for chain, cm in zip(g, chain_means, strict=True)
                )
                / m_n
            )
        super_means.append(super_mean)
        within.append(b_k + w_k)
    overall = sum(super_means) / k_n
    b_nu = sum((s - overall) ** 2 for s in super_means) / (k_n - 1)
    w_nu = sum(within) / k_n
    return (1 + b_nu / w_nu) ** 0.5


def _ar1(rng, shape, rho, start):
    """AR(1) chains x_t = rho x_{t-1} + sqrt(1 - rho^2) e_t (stationary variance 1)."""
    n_chain, n_draw = shape
    x = np.empty(shape)
    prev = np.broadcast_to(start, (n_chain,)).astype(float)
    scale = np.sqrt(1 - rho**2)
    for t in range(n_draw):
        prev = rho * prev + scale * rng.normal(size=n_chain)
        x[:, t] = prev
    return x


def test_matches_the_definitions_on_a_small_example():
    rng = np.random.default_rng(0)
    for k, m, n in [(2, 2, 2), (3, 4, 5), (4, 1, 6), (3, 5, 1)]:
        draws = rng.normal(size=(k * m, n)) + rng.normal(size=(k * m, 1))
        labels = np.repeat(np.arange(k), m)
        assert nested_rhat(draws, labels) == pytest.approx(
            _reference_nested_rhat(draws, labels), rel=1e-12
        )


def test_one_chain_per_superchain_is_classic_rhat_without_its_n_minus_one_factor():
    rng = np.random.default_rng(1)
    draws = rng.normal(size=(6, 40)) + 0.3 * rng.normal(size=(6, 1))
    n = draws.shape[1]
    w = draws.var(axis=1, ddof=1).mean()
    b = n * draws.mean(axis=1).var(ddof=1)
    classic_sq = ((n - 1) / n * w + b / n) / w
    nr = nested_rhat(draws, np.arange(6))
    assert nr**2 == pytest.approx(classic_sq + 1 / n, rel=1e-12)


def test_iid_normal_chains_are_within_0_005_of_one():
    rng = np.random.default_rng(2)
    draws = rng.normal(size=(64, 500))
    assert abs(nested_rhat(draws, np.repeat(np.arange(4), 16)) - 1) < 0.005


def test_superchains_with_different_means_are_flagged():
    rng = np.random.default_rng(3)
    offsets = np.array([0.0, 0.5, 1.0, 1.5])
    labels = np.repeat(np.arange(4), 16)
    draws = rng.normal(size=(64, 200)) + offsets[labels][:, None]
    nr = nested_rhat(draws, labels)
    assert nr > 1.01
    # B̂ν -> var(offsets) and Ŵν -> 1 for unit-variance chains.
    assert nr == pytest.approx(np.sqrt(1 + offsets.var(ddof=1)), abs=0.03)


def test_many_short_ar1_chains_nested_rhat_passes_once_superchains_have_mixed():
    """Plain R-hat stays high for 512 chains of 50 autocorrelated draws; nested R-hat does not."""
    rng = np.random.default_rng(4)
    k, m, n, rho = 4, 128, 50, 0.9
    labels = np.repeat(np.arange(k), m)
    starts = np.array([-6.0, -2.0, 2.0, 6.0])[labels]  # overdispersed superchain starts
    # Before mixing: 10 steps after the common starts, chains still remember them.
    early = _ar1(rng, (k * m, 10), rho, starts)
    assert nested_rhat(early, labels) > 1.1
    # After 200 warm-up steps (rho^200 ~ 7e-10) every superchain has forgotten its start.
    mixed = _ar1(rng, (k * m, 200 + n), rho, starts)[:, 200:]
    plain = rhat(mixed)
    nr = nested_rhat(mixed, labels)
    assert plain > 1.05  # what DESIGN §6 warns about: plain R-hat needs ~100 tau per chain
    assert nr < 1.01


def test_nested_rhat_of_stationary_ar1_chains_matches_its_expectation():
    """E[nR̂² - 1] ≈ Var(chain mean) / (M E[Ŵν]) for independent stationary chains.

    Checks the denominators: 400 replications (as parameters) of K = 4 superchains of M = 32
    AR(1) chains of N = 50 draws.
    """
    rng = np.random.default_rng(10)
    k, m, n, rho, reps = 4, 32, 50, 0.9, 400
    x = np.empty((k * m, n, reps))
    prev = rng.normal(size=(k * m, reps))  # the stationary distribution N(0, 1)
    for t in range(n):
        prev = rho * prev + np.sqrt(1 - rho**2) * rng.normal(size=prev.shape)
        x[:, t] = prev
    lags = np.arange(1, n)
    var_mean = (1 + 2 * np.sum((1 - lags / n) * rho**lags)) / n  # exact Var of a chain mean
    # Ŵν = B̃ + W̃ with E[B̃] = Var(mean) and E[W̃] = N (1 - Var(mean)) / (N - 1).
    w_nu = var_mean + n * (1 - var_mean) / (n - 1)
    nr = nested_rhat_params(x, np.repeat(np.arange(k), m))
    assert np.mean(nr**2 - 1) == pytest.approx(var_mean / m / w_nu, rel=0.12)


def test_invariant_to_chain_order_within_superchains_and_to_labels():
    rng = np.random.default_rng(5)
    labels = np.repeat(np.arange(3), 5)
    draws = rng.normal(size=(15, 30)) + labels[:, None] * 0.2
    ref = nested_rhat(draws, labels)
    perm = np.concatenate([rng.permutation(np.flatnonzero(labels == k)) for k in range(3)])
    assert nested_rhat(draws[perm], labels[perm]) == pytest.approx(ref, rel=1e-12)
    shuffled = rng.permutation(15)  # chains interleaved, labels follow them
    assert nested_rhat(draws[shuffled], labels[shuffled]) == pytest.approx(ref, rel=1e-12)
    relabelled = np.array([7, 3, 11])[labels]
    assert nested_rhat(draws, relabelled) == pytest.approx(ref, rel=1e-12)


def test_vectorised_version_equals_per_parameter_values():
    rng = np.random.default_rng(6)
    labels = np.repeat(np.arange(4), 8)
    draws = rng.normal(size=(32, 25, 3)) * np.array([1.0, 10.0, 0.01])
    draws[labels == 0, :, 1] += 50.0
    vec = nested_rhat_params(draws, labels)
    each = [nested_rhat(draws[..., p], labels) for p in range(3)]
    np.testing.assert_allclose(vec, each, rtol=1e-12)
    assert vec[1] > 1.5 and vec[0] < 1.02


def test_degenerate_and_bad_input():
    labels = np.repeat(np.arange(2), 3)
    assert nested_rhat(np.ones((6, 10)), labels) == np.inf  # stuck chains never pass
    with pytest.raises(BadInput, match="at least two superchains"):
        nested_rhat(np.zeros((4, 5)), np.zeros(4, dtype=int))
    with pytest.raises(BadInput, match="equal size"):
        nested_rhat(np.zeros((5, 5)), np.array([0, 0, 0, 1, 1]))
    with pytest.raises(BadInput, match="integer labels"):
        nested_rhat(np.zeros((4, 5)), np.array([0.0, 0.0, 1.0, 1.0]))
    bad = np.zeros((6, 10))
    bad[2, 3] = np.nan
    with pytest.raises(BadInput, match="1 of 60 draws are NaN"):
        nested_rhat(bad, labels)
    with pytest.raises(BadInput, match="two chains or two draws"):
        nested_rhat(np.zeros((2, 1)), np.array([0, 1]))


def test_integrated_time_of_ar1_chains():
    rng = np.random.default_rng(7)
    rho = 0.5
    x = _ar1(rng, (32, 4000), rho, rng.normal(size=32)).T[:, :, None]  # (steps, walkers, 1)
    x = np.concatenate([x, np.zeros_like(x)], axis=2)  # a constant second parameter
    tau = integrated_time(x)
    assert tau[0] == pytest.approx((1 + rho) / (1 - rho), rel=0.1)
    assert tau[1] == np.inf
    stuck = x[:, :, :1].copy()
    stuck[:, 5, 0] = 0.3  # one walker never moves: not mixed, whatever the others do
    assert integrated_time(stuck)[0] == np.inf
    assert np.all(integrated_time(x[:1]) == np.inf)


def test_ess_and_rhat_on_iid_draws():
    rng = np.random.default_rng(8)
    draws = rng.normal(size=(8, 500, 2))
    np.testing.assert_allclose(ess_bulk(draws), 4000, rtol=0.15)
    np.testing.assert_allclose(ess_tail(draws), 4000, rtol=0.2)
    np.testing.assert_allclose(rhat(draws), 1.0, atol=0.01)
    assert isinstance(ess_bulk(draws[..., 0]), float)
    # Strongly autocorrelated chains have far fewer effective draws (ESS ≈ N / τ = 4000 / 19).
    ar = np.stack([_ar1(rng, (8, 500), 0.9, rng.normal(size=8))], axis=-1)
    assert ess_bulk(ar[..., 0]) == pytest.approx(4000 / 19, rel=0.35)


def test_convergence_verdict_and_report():
    rng = np.random.default_rng(9)
    labels = np.repeat(np.arange(4), 16)
    iid = rng.normal(size=(64, 100, 2))
    rep = convergence(iid, labels, ["a", "b"])
    assert rep["converged"] is True
    assert set(rep["parameters"]["a"]) == {
        "nested_rhat",
        "rhat",
        "ess_bulk",
        "ess_tail",
        "tau",
        "n_over_tau",
    }
    assert rep["parameters"]["a"]["tau"] == pytest.approx(1.0, abs=0.3)
    assert rep["n_superchains"] == 4 and rep["n_draws"] == 100
    assert rep["max_nested_rhat"] < 1.01 and rep["min_ess_bulk"] > 4000
    # Too few effective draws for the threshold.
    assert convergence(iid, labels, ["a", "b"], min_ess=10_000)["converged"] is False
    # One unmixed parameter is enough to fail.
    shifted = iid.copy()
    shifted[labels == 3, :, 1] += 1.0
    rep = convergence(shifted, labels, ["a", "b"])
    assert rep["converged"] is False and rep["parameters"]["b"]["nested_rhat"] > 1.01
    # A tau measured elsewhere (in steps, on thinned draws) is reported as given.
    rep = convergence(iid, labels, ["a", "b"], tau=np.array([4.0, 6.0]), steps_per_draw=3)
    assert rep["parameters"]["b"]["n_over_tau"] == pytest.approx(100 * 3 / 6.0)
    with pytest.raises(BadInput, match="draws must be"):
        convergence(iid, labels, ["a"])
