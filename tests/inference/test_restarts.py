"""When an ensemble is stuck (bayesbrdf.inference.restarts), against Gaussian oracles."""

import numpy as np
import pytest
from scipy import stats

from bayesbrdf.inference.restarts import LOG_MASS_GAP, log_mass, stuck

P = 12


def _ensemble(rng, mean, cov, n=2400, offset=0.0):
    """Draws of a Gaussian and their log density plus ``offset`` (the log of its mass)."""
    x = rng.multivariate_normal(mean, cov, size=n)
    return x, stats.multivariate_normal(mean, cov).logpdf(x) + offset


def _cov(rng, p=P):
    a = rng.standard_normal((p, p))
    scales = np.exp(rng.uniform(-6, 0, size=p))  # sds from 0.0025 to 1, correlated
    return (a @ a.T / p + 0.1 * np.eye(p)) * np.outer(scales, scales)


@pytest.mark.parametrize("offset", [0.0, -37.5, 812.0])
def test_log_mass_of_a_correlated_gaussian_is_its_normalisation(offset):
    rng = np.random.default_rng(3)
    x, lp = _ensemble(rng, rng.standard_normal(P), _cov(rng), n=20000, offset=offset)
    assert log_mass(x, lp) == pytest.approx(offset, abs=0.2)


def test_log_mass_is_minus_infinity_for_degenerate_draws():
    x = np.zeros((100, 3))
    assert log_mass(x, np.zeros(100)) == -np.inf
    x = np.random.default_rng(0).standard_normal((100, 3))
    assert log_mass(x, np.where(np.arange(100) == 5, -np.inf, 0.0)) == -np.inf


def test_an_ensemble_in_a_narrow_basin_hundreds_of_nats_lower_is_stuck():
    rng = np.random.default_rng(1)
    cov = _cov(rng)
    good = [_ensemble(rng, np.zeros(P), cov) for _ in range(3)]
    trap = _ensemble(rng, np.full(P, 5.0), 0.01 * cov, offset=-350.0)
    x, lp = zip(*[*good, trap], strict=True)
    found, reference = stuck(x, lp, references=[True] * 4, candidates=[True] * 4)
    assert found == [3] and reference in (0, 1, 2)
    # not when it may not be restarted, nor when no other ensemble may serve as reference
    assert stuck(x, lp, references=[True] * 4, candidates=[True] * 3 + [False])[0] == []
    assert stuck(x, lp, references=[False] * 3 + [True], candidates=[True] * 4) == ([], 3)


def test_ensembles_of_one_mode_are_never_stuck_even_with_correlated_draws():
    """32 walkers x 75 steps of AR(1) chains (lag-1 correlation 0.95) in one Gaussian: the
    estimates of two ensembles differ by far less than the gap, over 30 seeds."""
    rng = np.random.default_rng(7)
    cov = _cov(rng)
    chol = np.linalg.cholesky(cov)
    law = stats.multivariate_normal(np.zeros(P), cov)
    rho = 0.95
    masses = []
    for _ in range(30):
        x, lp = [], []
        for _k in range(4):
            e = rng.standard_normal((75, 32, P))
            z = np.empty_like(e)
            z[0] = e[0]
            for t in range(1, 75):
                z[t] = rho * z[t - 1] + np.sqrt(1 - rho**2) * e[t]
            draws = (z @ chol.T).reshape(-1, P)
            x.append(draws)
            lp.append(law.logpdf(draws))
        assert stuck(x, lp, references=[True] * 4, candidates=[True] * 4)[0] == []
        masses.append([log_mass(a, b) for a, b in zip(x, lp, strict=True)])
    spread = np.ptp(np.array(masses), axis=1)
    assert spread.max() < LOG_MASS_GAP / 3


def test_walkers_still_in_their_starting_ball_at_the_mode_are_not_stuck():
    """Their sample covariance is tiny (a low mass estimate), but their log posterior is high:
    the percentile rule keeps them."""
    rng = np.random.default_rng(2)
    cov = _cov(rng)
    law = stats.multivariate_normal(np.zeros(P), cov)
    x, lp = map(list, zip(*[_ensemble(rng, np.zeros(P), cov) for _ in range(3)], strict=True))
    ball = rng.multivariate_normal(np.zeros(P), 1e-4 * cov, size=2400)
    assert log_mass(ball, law.logpdf(ball)) < log_mass(x[0], lp[0]) - LOG_MASS_GAP
    found, _ = stuck([*x, ball], [*lp, law.logpdf(ball)], references=[True] * 4,
                     candidates=[True] * 4)  # fmt: skip
    assert found == []


def test_a_separate_mode_with_a_share_of_the_mass_is_left_alone():
    """A broad mode elsewhere whose peak is far lower but whose mass is within the gap."""
    rng = np.random.default_rng(4)
    cov = _cov(rng)
    main = [_ensemble(rng, np.zeros(P), cov) for _ in range(3)]
    broad = _ensemble(rng, np.full(P, 3.0), 9.0 * cov, offset=-(LOG_MASS_GAP - 3.0))
    peak = [stats.multivariate_normal(np.zeros(P), s * cov).logpdf(np.zeros(P)) for s in (1, 9)]
    assert peak[0] - (peak[1] - (LOG_MASS_GAP - 3.0)) > 15  # its log density is far lower
    x, lp = zip(*[*main, broad], strict=True)
    assert stuck(x, lp, references=[True] * 4, candidates=[True] * 4)[0] == []
