"""The joint smoothness prior of a tabulated NDF's spline coefficients (kind ``rw2``)."""

import numpy as np
import pytest
from scipy import stats

from bayesbrdf.core.errors import BadInput
from bayesbrdf.inference.priors import RW2_SLOPE, default_priors, load_priors
from bayesbrdf.physics.model import ModelSpec

SPEC = ModelSpec.parse("lambert+tabulated+diffraction", ndf_knots=7, ndf_prior_scale=2.0)
NAMES = (*SPEC.parameter_names, "sigma0")


def _independent_log_prior(ps, z: np.ndarray) -> float:
    """Every term written out with scipy.stats, in sampler coordinates."""
    x = ps.from_unconstrained(z)
    total = 0.0
    for i, name in enumerate(NAMES):
        prior = ps[name]
        if name.startswith("ndf_c"):
            continue
        total += float(prior.logpdf_sampler(z[i]))
    c = np.concatenate([[0.0], [x[NAMES.index(f"ndf_c{k}")] for k in range(1, 7)]])
    tau = x[NAMES.index("ndf_tau")]
    total += stats.norm(0.0, tau).logpdf(np.diff(c, 2)).sum()
    total += stats.norm(RW2_SLOPE["slope_mu"], RW2_SLOPE["slope_sigma"]).logpdf(c[1] - c[0])
    return total


def test_log_prior_matches_an_independent_evaluation():
    ps = default_priors(NAMES, ndf_prior_scale=SPEC.ndf_prior_scale)
    assert ps["ndf_tau"].params == {"sigma": 2.0} and ps["ndf_tau"].coordinate == "log"
    rng = np.random.default_rng(0)
    x = ps.sample(rng, 20)
    z = ps.to_unconstrained(x)
    lp = ps.log_prior(z)
    for i in range(len(z)):
        assert lp[i] == pytest.approx(_independent_log_prior(ps, z[i]), rel=1e-10, abs=1e-9)


def test_prior_draws_follow_the_random_walk():
    ps = default_priors(NAMES)
    x = ps.sample(np.random.default_rng(1), 20000)
    c = np.concatenate(
        [np.zeros((len(x), 1)), x[:, [NAMES.index(f"ndf_c{k}") for k in range(1, 7)]]], axis=1
    )
    tau = x[:, NAMES.index("ndf_tau")]
    u = np.diff(c, 2, axis=1) / tau[:, None]  # standard normal if the walk is right
    assert abs(u.mean()) < 0.03 and abs(u.std() - 1.0) < 0.03
    slope = c[:, 1]
    assert abs(slope.mean() - RW2_SLOPE["slope_mu"]) < 0.3
    assert abs(slope.std() - RW2_SLOPE["slope_sigma"]) < 0.3


def test_coefficients_are_unbounded_identity_coordinates():
    ps = default_priors(NAMES)
    bounds = ps.sampler_bounds()
    for k in range(1, 7):
        i = NAMES.index(f"ndf_c{k}")
        assert ps[f"ndf_c{k}"].coordinate == "identity"
        assert tuple(bounds[i]) == (-np.inf, np.inf)


def test_log_prior_is_never_nan():
    ps = default_priors(NAMES)
    z = ps.to_unconstrained(ps.sample(np.random.default_rng(2), 3))
    z[0, NAMES.index("ndf_c3")] = np.nan
    z[1, NAMES.index("ndf_tau")] = -np.inf  # τ = 0
    z[2, NAMES.index("ndf_c2")] = 1e200
    lp = ps.log_prior(z)
    assert not np.isnan(lp).any()
    assert lp[0] == -np.inf and lp[1] == -np.inf and lp[2] == -np.inf


def test_priors_files_may_set_tau_but_not_the_coefficients(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('[priors.ndf_tau]\nkind = "halfnormal"\nsigma = 0.5\n')
    assert load_priors(good, NAMES)["ndf_tau"].params == {"sigma": 0.5}
    bad = tmp_path / "bad.toml"
    bad.write_text('[priors.ndf_c2]\nkind = "normal"\nmu = 0\nsigma = 1\n')
    with pytest.raises(BadInput, match="one joint smoothness prior"):
        load_priors(bad, NAMES)
    sneaky = tmp_path / "sneaky.toml"
    sneaky.write_text('[priors.ks]\nkind = "rw2"\nslope_mu = 0\nslope_sigma = 1\n')
    with pytest.raises(BadInput, match="unknown kind 'rw2'"):
        load_priors(sneaky, NAMES)


def test_bad_prior_scale_is_one_line():
    with pytest.raises(BadInput, match="sigma must be > 0"):
        default_priors(NAMES, ndf_prior_scale=0.0)
