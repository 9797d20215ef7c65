"""Ensemble starts when the MAP sits on a bound of the support (e.g. kd = 0 on a metal)."""

import numpy as np

from bayesbrdf.inference.start import MapResult, ensemble_starts


def test_starts_from_a_map_on_bounds_stay_inside_without_warnings():
    """Five unit-interval parameters whose mode is at 0 plus one wide log-scale one."""
    lo = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -14.0])
    hi = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 9.0])

    def log_post(z):
        z = np.atleast_2d(z)
        inside = np.all((z > lo) & (z < hi), axis=1)
        v = -200.0 * z[:, :5].sum(axis=1) - 0.5 * (z[:, 5] - 1.0) ** 2
        return np.where(inside, v, -np.inf)

    z0 = np.array([2e-5] * 5 + [1.0])  # the optimiser's inner bound, as find_map leaves it
    m = MapResult(z=z0, log_post=float(log_post(z0)[0]), optima=z0[None],
                  optima_log_post=np.zeros(1), n_evaluations=0)  # fmt: skip
    starts = ensemble_starts(
        log_post,
        m,
        n_ensembles=3,
        n_walkers=16,
        bounds=np.column_stack([lo, hi]),
        rng=np.random.default_rng(0),
    )
    assert starts.shape == (3, 16, 6)
    flat = starts.reshape(-1, 6)
    assert np.all((flat > lo) & (flat < hi))
    assert np.all(np.isfinite(log_post(flat)))
    # The ensembles are still distinct (overdispersed), not collapsed onto the MAP.
    centres = starts.mean(axis=1)
    assert np.ptp(centres[:, 5]) > 0.1


def test_map_search_quiet_where_its_line_search_leaves_the_support():
    """A log posterior that is −inf beyond a constraint inside the bounds (z0 > 6).

    L-BFGS-B's first trial from (0, 2) is the bound z0 = 10, where both difference probes
    are −inf (their difference NaN): the search must back off quietly (pytest turns warnings
    into errors) and still find the mode.
    """
    from bayesbrdf.inference.start import find_map

    def log_post(z):
        z = np.atleast_2d(z)
        v = -0.5 * (((z[:, 0] - 3.0) / 0.5) ** 2 + z[:, 1] ** 2)
        return np.where(z[:, 0] > 6.0, -np.inf, v)

    bounds = np.array([[-10.0, 10.0], [-10.0, 10.0]])
    m = find_map(log_post, np.array([[0.0, 2.0]]), bounds=bounds, n_starts=1)
    np.testing.assert_allclose(m.z, [3.0, 0.0], atol=1e-4)


def test_map_search_in_logit_coordinates_moves_the_interval_position():
    """A start where a logit coordinate saturates: the search in t reaches the mode.

    Target in z = logit t: a narrow likelihood at t = 0.9 (sd 1e-3) plus the Jacobian
    log t (1 − t); a second, ordinary coordinate. From z = 12 (t = 0.999994), where the
    gradient in z is scaled by t (1 − t) = 6e-6, the result is the mode, in z.
    """
    from bayesbrdf.inference.start import find_map

    def log_post(z):
        z = np.atleast_2d(z)
        t = np.exp(-np.logaddexp(0.0, -z[:, 0]))
        jac = -np.logaddexp(0.0, -z[:, 0]) - np.logaddexp(0.0, z[:, 0])
        return -0.5 * ((t - 0.9) / 1e-3) ** 2 + jac - 0.5 * (z[:, 1] - 2.0) ** 2

    start = np.array([[12.0, 0.0]])
    bounds = np.array([[-np.inf, np.inf], [-np.inf, np.inf]])
    z_mode = np.log(0.9 / 0.1)
    found = find_map(log_post, start, bounds=bounds, n_starts=1, interval=np.array([True, False]))
    np.testing.assert_allclose(found.z, [z_mode, 2.0], atol=1e-3)
    assert found.log_post == float(log_post(found.z)[0])
    assert found.optima.shape == (1, 2)


def test_map_search_in_logit_coordinates_reaches_a_mode_beyond_its_t_edge():
    """A mode at t = 1e-9 (a fabric's F0): beyond the search in t's edge, t ≥ 2e-5.

    Target in z: a normal at z = logit(1e-9) ≈ −20.7 (sd 0.5), plus an ordinary coordinate.
    From a start inside (z = −3), the search in t stops at its edge (z ≈ −10.8, 200 nats
    below the mode); from a start beyond the edge (z = −20), the search in t would clip it
    to the edge. Both must end at the mode.
    """
    from bayesbrdf.inference.start import find_map

    z_mode = np.log(1e-9 / (1.0 - 1e-9))

    def log_post(z):
        z = np.atleast_2d(z)
        return -0.5 * ((z[:, 0] - z_mode) / 0.5) ** 2 - 0.5 * (z[:, 1] - 2.0) ** 2

    bounds = np.array([[-np.inf, np.inf], [-np.inf, np.inf]])
    for z0 in (-3.0, -20.0):
        found = find_map(
            log_post, np.array([[z0, 0.0]]), bounds=bounds, n_starts=1,
            interval=np.array([True, False]),
        )  # fmt: skip
        np.testing.assert_allclose(found.z, [z_mode, 2.0], atol=1e-3)
        assert found.log_post == float(log_post(found.z)[0])
        np.testing.assert_array_equal(found.optima[0], found.z)
