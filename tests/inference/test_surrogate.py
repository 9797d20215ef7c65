"""The pilot-fitted surrogate of the log posterior, against closed-form targets."""

import numpy as np
import pytest

from bayesbrdf.inference.surrogate import QuadraticSurrogate, fit_surrogate

RNG = np.random.default_rng(7)
A = np.array([[2.0, 0.6, 0.0], [0.6, 1.0, -0.3], [0.0, -0.3, 3.0]])
MU = np.array([0.5, -1.0, 2.0])


def quadratic(z: np.ndarray) -> np.ndarray:
    d = z - MU
    return 12.0 - 0.5 * np.einsum("ni,ij,nj->n", d, A, d)


def noise_form(z: np.ndarray, floor: float = 0.04) -> np.ndarray:
    """A Gaussian log-likelihood in a noise scale: ``-½ Q(θ)/(σ² + v) - (N/2) log(σ² + v)``
    plus the half-normal(0.3) prior of σ in ``s = log σ`` (with its Jacobian), θ = z[:, :2]."""
    theta, s = z[:, :2], z[:, 2]
    var = np.exp(2.0 * s) + floor
    d = theta - MU[:2]
    q = 1.0 + 2.0 * np.einsum("ni,ij,nj->n", d, A[:2, :2], d)
    return -0.5 * q / var - 0.5 * 20 * np.log(var) + s - np.exp(2.0 * s) / (2 * 0.09)


def _points(n: int, scale: float = 0.3) -> np.ndarray:
    return MU + scale * RNG.normal(size=(n, 3))


def _spread(error: np.ndarray) -> float:
    """Only differences of the surrogate matter (acceptance ratios): its error's sd."""
    return float(np.std(error))


def test_a_quadratic_target_is_recovered_to_rounding():
    z = _points(400)
    sur = fit_surrogate(z, quadratic(z))
    assert sur is not None and sur.noise_column == -1 and sur.n_points == 400
    fresh = _points(200, scale=0.2)
    assert _spread(sur(fresh) - quadratic(fresh)) < 1e-9
    assert sur.rms < 1e-9


def test_the_noise_form_fits_what_a_quadratic_cannot():
    z = _points(600)
    z[:, 2] = np.log(0.2) + 0.5 * RNG.normal(size=600)  # σ from ~0.07 to ~0.5 around √v = 0.2
    lp = noise_form(z)
    plain = fit_surrogate(z, lp)
    noisy = fit_surrogate(z, lp, noise_column=2, floor=0.04)
    fresh = _points(300, scale=0.2)
    fresh[:, 2] = np.log(0.2) + 0.3 * RNG.normal(size=300)
    exact = noise_form(fresh)
    assert _spread(noisy(fresh) - exact) < 1e-6
    assert _spread(plain(fresh) - exact) > 0.2


def test_outside_the_fitted_box_the_surrogate_is_minus_infinity():
    z = _points(400)
    sur = fit_surrogate(z, quadratic(z))
    span = z.max(axis=0) - z.min(axis=0)
    inside = z.mean(axis=0)[None]
    outside = inside.copy()
    outside[0, 1] = z[:, 1].max() + 1.01 * span[1]
    edge = inside.copy()
    edge[0, 1] = z[:, 1].max() + 0.99 * span[1]
    assert np.isfinite(sur(inside)[0]) and np.isfinite(sur(edge)[0])
    assert sur(outside)[0] == -np.inf


def test_arrays_round_trip_to_the_same_surrogate():
    z = _points(600)
    z[:, 2] = np.log(0.2) + 0.5 * RNG.normal(size=600)
    sur = fit_surrogate(z, noise_form(z), noise_column=2, floor=0.04)
    back = QuadraticSurrogate.from_arrays(sur.to_arrays())
    np.testing.assert_array_equal(back(z), sur(z))
    assert (back.noise_column, back.floor, back.n_points) == (2, 0.04, sur.n_points)


def test_repeats_non_finite_and_far_draws_are_left_out():
    z = _points(300)
    lp = quadratic(z)
    repeated = np.vstack([z, z[:50]])
    with_bad = np.vstack([repeated, [[np.nan, 0.0, 0.0]], z[:1] + 5.0])
    lp_bad = np.concatenate([lp, lp[:50], [0.0], [lp.max() - 1e3]])
    sur = fit_surrogate(with_bad, lp_bad)
    assert sur.n_points == 300


@pytest.mark.parametrize("n", [0, 20])
def test_too_few_draws_give_no_surrogate(n):
    z = _points(n)
    assert fit_surrogate(z, quadratic(z) if n else np.empty(0)) is None


def test_too_few_draws_for_the_noise_form_fall_back_to_the_quadratic():
    # 3 coordinates: the noise form has 2 * 6 + 3 = 15 coefficients (45 draws needed), the
    # quadratic in all three 10 (30 draws): 40 draws fit the quadratic.
    z = _points(40)
    z[:, 2] = np.log(0.2) + 0.5 * RNG.normal(size=40)
    sur = fit_surrogate(z, noise_form(z), noise_column=2, floor=0.04)
    assert sur is not None and sur.noise_column == -1 and sur.floor == 0.0
    assert sur.n_points == 40 and np.isfinite(sur(z)).all()
    enough = _points(60)
    enough[:, 2] = np.log(0.2) + 0.5 * RNG.normal(size=60)
    assert fit_surrogate(enough, noise_form(enough), noise_column=2, floor=0.04).noise_column == 2


def test_the_box_is_cut_to_the_support():
    z = _points(400)
    free = fit_surrogate(z, quadratic(z))
    bounds = np.array([[-np.inf, np.inf], [-1.2, np.inf], [0.0, 2.1]])
    cut = fit_surrogate(z, quadratic(z), bounds=bounds)
    np.testing.assert_array_equal(cut.low, np.maximum(free.low, bounds[:, 0]))
    np.testing.assert_array_equal(cut.high, np.minimum(free.high, bounds[:, 1]))
    assert cut.low[1] == -1.2 and cut.high[2] == 2.1  # the pilot's box reached past both
    outside = MU + np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 0.2]])  # z1 < -1.2, z2 > 2.1
    assert np.all(np.isneginf(cut(outside))) and np.all(np.isfinite(free(outside)))
