"""Priors: densities, sampling coordinates and their Jacobian, defaults, TOML overrides."""

import json
import math

import numpy as np
import pytest
from scipy import integrate, stats

from bayesbrdf.core.errors import BadInput
from bayesbrdf.inference.priors import (
    PARAMETER_NAMES,
    Prior,
    PriorSet,
    default_priors,
    load_priors,
)

# One prior of every kind and coordinate system, each with its scipy.stats twin as the truth.
CASES = {
    "uniform": (Prior("uniform", {"low": 0.05, "high": 10.0}), stats.uniform(0.05, 9.95)),
    "loguniform": (
        Prior("loguniform", {"low": 1e-6, "high": 1e4}),
        stats.loguniform(1e-6, 1e4),
    ),
    "normal": (Prior("normal", {"mu": 1.5, "sigma": 0.3}), stats.norm(1.5, 0.3)),
    "halfnormal": (Prior("halfnormal", {"sigma": 0.1}), stats.halfnorm(scale=0.1)),
    "truncnormal": (
        Prior("truncnormal", {"mu": 0.0, "sigma": 1.0, "low": -0.5, "high": 2.0}),
        stats.truncnorm(-0.5, 2.0),
    ),
    "truncnormal-half": (
        Prior("truncnormal", {"mu": 1.0, "sigma": 2.0, "low": 0.5, "high": math.inf}),
        stats.truncnorm(-0.25, math.inf, loc=1.0, scale=2.0),
    ),
    "truncnormal-tail": (
        Prior("truncnormal", {"mu": 0.0, "sigma": 1.0, "low": 5.0, "high": 6.0}),
        stats.truncnorm(5.0, 6.0),
    ),
    "exponential": (Prior("exponential", {"mu": 10.0, "low": 2.0}), stats.expon(2.0, 10.0)),
}
QUANTILES = np.array([0.05, 0.25, 0.5, 0.75, 0.95])


def _z_window(prior: Prior) -> tuple[float, float]:
    """A finite window of sampling coordinates holding all but a negligible mass."""
    lo, hi = prior.sampler_bounds()
    if math.isfinite(lo) and math.isfinite(hi):
        return lo, hi
    if prior.coordinate == "logit":  # tails e^-|z|: 2e-9 of the mass outside
        return -20.0, 20.0
    if prior.coordinate == "identity":
        mu, sd = prior.params["mu"], prior.params["sigma"]
        return mu - 9 * sd, mu + 9 * sd
    scale = prior.params.get("sigma", prior.params.get("mu", 1.0))
    return max(lo, math.log(scale) - 16.0), min(hi, math.log(scale) + 3.5)


@pytest.mark.parametrize("case", CASES)
def test_logpdf_matches_scipy_and_integrates_to_one(case):
    prior, truth = CASES[case]
    low, high = prior.support
    x = truth.ppf(np.linspace(0.01, 0.99, 9))
    np.testing.assert_allclose(prior.logpdf(x), truth.logpdf(x), rtol=1e-9, atol=1e-9)
    if prior.kind == "loguniform":  # integrate in u = log x (dx = e^u du) for accuracy
        total, _ = integrate.quad(
            lambda u: math.exp(float(prior.logpdf(math.exp(u))) + u), math.log(low), math.log(high)
        )
    else:
        total, _ = integrate.quad(lambda t: math.exp(float(prior.logpdf(t))), low, high)
    assert total == pytest.approx(1.0, abs=1e-7)


@pytest.mark.parametrize("case", CASES)
def test_sampler_density_integrates_to_one(case):
    prior, _ = CASES[case]
    lo, hi = _z_window(prior)
    total, _ = integrate.quad(
        lambda z: math.exp(float(prior.logpdf_sampler(z))), lo, hi, limit=200, points=None
    )
    assert total == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("case", CASES)
def test_sampling_z_under_log_prior_reproduces_the_prior(case):
    """Rejection-sample z from exp(log_prior(z)); x(z) must follow the prior (Jacobian)."""
    prior, truth = CASES[case]
    ps = PriorSet(["p"], {"p": prior})
    rng = np.random.default_rng(12345)
    lo, hi = _z_window(prior)
    grid = np.linspace(lo, hi, 20001)[:, None]
    lp_max = ps.log_prior(grid).max()
    z = rng.uniform(lo, hi, size=(400_000, 1))
    keep = np.log(rng.uniform(size=z.shape[0])) < ps.log_prior(z) - lp_max
    x = ps.from_unconstrained(z[keep])[:, 0]
    assert x.size > 20_000
    ecdf = np.searchsorted(np.sort(x), truth.ppf(QUANTILES)) / x.size
    np.testing.assert_allclose(ecdf, QUANTILES, atol=0.012)


@pytest.mark.parametrize("case", CASES)
def test_prior_sample_follows_the_prior(case):
    prior, truth = CASES[case]
    x = prior.sample(np.random.default_rng(7), 40_000)
    low, high = prior.support
    assert np.all((x >= low) & (x <= high))
    ecdf = np.searchsorted(np.sort(x), truth.ppf(QUANTILES)) / x.size
    np.testing.assert_allclose(ecdf, QUANTILES, atol=0.01)


def _log_expit(z):
    return -np.logaddexp(0.0, -z)


def test_log_prior_is_prior_plus_log_jacobian():
    names = ["alpha", "F0_R", "sigma0", "nu", "psd_c"]
    ps = default_priors(names)
    x = np.array([[0.05, 0.3, 0.02, 7.0, 2.0], [0.9, 0.99, 0.4, 2.5, 9.9]])
    z = ps.to_unconstrained(x)
    # logit: x = low + (high - low) t (t = expit z; in log x for alpha), dt/dz = t (1 - t).
    t_alpha = (np.log(x[:, 0]) - math.log(1e-4)) / math.log(1e4)
    np.testing.assert_allclose(z[:, 0], np.log(t_alpha / (1.0 - t_alpha)), rtol=1e-12)
    np.testing.assert_allclose(z[:, 1], np.log(x[:, 1] / (1.0 - x[:, 1])), rtol=1e-12)
    t_c = (x[:, 4] - 0.05) / 9.95
    alpha = -np.log(x[:, 0]) - math.log(math.log(1e4)) + np.log(x[:, 0] * math.log(1e4))
    alpha += np.log(t_alpha * (1.0 - t_alpha))
    f0 = np.log(x[:, 1] * (1.0 - x[:, 1]))
    psd_c = -math.log(9.95) + np.log(9.95 * t_c * (1.0 - t_c))
    # log: x = shift + e^z, so log|dx/dz| = log(x - shift).
    sigma0 = stats.halfnorm(scale=0.1).logpdf(x[:, 2]) + np.log(x[:, 2])
    nu = stats.expon(2.0, 10.0).logpdf(x[:, 3]) + np.log(x[:, 3] - 2.0)
    np.testing.assert_allclose(ps.log_prior(z), alpha + f0 + sigma0 + nu + psd_c, rtol=1e-11)
    np.testing.assert_allclose(ps.from_unconstrained(z), x, rtol=1e-12)


def test_bounded_truncnormal_logit_density():
    prior = CASES["truncnormal"][0]
    z = np.linspace(-30.0, 30.0, 13)
    x = -0.5 + 2.5 * np.exp(_log_expit(z))
    expect = stats.truncnorm(-0.5, 2.0).logpdf(x) + math.log(2.5) + _log_expit(z)
    expect += _log_expit(-z)
    np.testing.assert_allclose(prior.logpdf_sampler(z), expect, rtol=1e-10)


def test_logit_coordinates_reach_the_bounds_without_nan():
    ps = default_priors(["kd_R", "alpha", "psd_A"])
    x = np.array([[0.0, 1e-4, 1e4], [1.0, 1.0, 1e-6]])
    z = ps.to_unconstrained(x)  # on a bound: LOGIT_EDGE inside
    assert np.all(np.isfinite(z)) and np.all(np.abs(z) < 28.0)
    np.testing.assert_allclose(ps.from_unconstrained(z), x, rtol=1e-9, atol=1e-12)
    far = np.array([[-800.0, -800.0, 800.0], [800.0, 800.0, -800.0]])
    np.testing.assert_allclose(ps.from_unconstrained(far), x, rtol=1e-14)  # no overflow
    lp = ps.log_prior(far)
    assert np.all(np.isfinite(lp)) and np.all(lp < -2000.0)


def test_log_prior_is_minus_inf_outside_the_support_and_never_nan():
    ps = default_priors(["alpha", "kd_R", "sigma0", "nu", "ndf_tau"])
    z = ps.to_unconstrained(np.array([0.1, 0.5, 0.05, 4.0, 1.0]))
    bad = np.tile(z, (8, 1))
    bad[0, 0] = np.inf  # logit coordinates: any finite z is inside
    bad[1, 1] = -np.inf
    bad[2, 1] = np.nan
    bad[3, 2] = np.nan
    bad[4, 3] = np.inf
    bad[5, 3] = -np.inf  # nu -> its shift: the density of z vanishes
    bad[6, 2] = 800.0  # exp overflows
    bad[7, 4] = 400.0  # exp is finite, its square overflows (no warning: -inf is right)
    lp = ps.log_prior(bad)
    assert lp.shape == (8,)
    assert np.all(lp == -np.inf)
    assert np.isfinite(ps.log_prior(z[None, :])).all()
    # A normal prior keeps identity coordinates; a support (-inf, high] keeps its wall.
    upper = Prior("truncnormal", {"mu": 0.0, "sigma": 1.0, "low": -math.inf, "high": 1.0})
    assert upper.coordinate == "identity" and upper.logpdf_sampler(1.5) == -np.inf


def test_log_prior_handles_any_leading_shape():
    ps = default_priors(["alpha", "ks"])
    z = ps.to_unconstrained(ps.sample(np.random.default_rng(0), 24)).reshape(2, 3, 4, 2)
    lp = ps.log_prior(z)
    assert lp.shape == (2, 3, 4)
    expected = np.sum(_log_expit(z) + _log_expit(-z), axis=-1)
    np.testing.assert_allclose(lp, expected, rtol=1e-12)


def test_to_unconstrained_refuses_values_outside_the_support():
    ps = default_priors(["alpha", "sigma0"])
    with pytest.raises(BadInput, match="'alpha' = 2.0 is outside"):
        ps.to_unconstrained(np.array([2.0, 0.1]))
    with pytest.raises(BadInput, match="'sigma0'"):
        ps.to_unconstrained(np.array([0.1, 0.0]))  # log coordinates never reach 0
    with pytest.raises(BadInput, match="'alpha' = nan"):
        ps.to_unconstrained(np.array([np.nan, 0.1]))


def test_coordinates_follow_the_design():
    names = list(PARAMETER_NAMES)
    ps = default_priors(names)
    for name in names:
        expect = "log" if name in ("sigma0", "nu", "ndf_tau") else "logit"
        assert ps[name].coordinate == expect, name
    assert default_priors(["ndf_c1", "ndf_tau"])["ndf_c1"].coordinate == "identity"
    assert ps["alpha"].to_dict() == {
        "kind": "loguniform",
        "low": 1e-4,
        "high": 1.0,
        "coordinate": "logit",
    }
    assert ps["psd_c"].support == (0.05, 10.0)
    assert ps["lambda_R_over_G"].support == (0.8, 1.6)
    assert ps["lambda_B_over_G"].support == (0.6, 1.1)
    assert ps["nu"].support == (2.0, math.inf)
    rr = default_priors(["psd_c", "psd_c_G"], rayleigh_rice=True)
    assert rr["psd_c"].support == rr["psd_c_G"].support == (1.05, 10.0)
    json.dumps(ps.to_dict())  # provenance must be JSON-ready


def test_default_priors_refuses_unknown_names():
    with pytest.raises(BadInput, match="unknown parameter 'alfa'.*valid names: kd_R"):
        default_priors(["alfa"])


def test_sampler_bounds():
    ps = default_priors(["alpha", "F0_G", "sigma0"])
    assert np.all(ps.sampler_bounds() == [-math.inf, math.inf])  # unbounded coordinates
    upper = Prior("truncnormal", {"mu": 0.0, "sigma": 1.0, "low": -math.inf, "high": 1.0})
    assert upper.sampler_bounds() == (-math.inf, 1.0)


@pytest.mark.parametrize(
    ("kind", "params", "message"),
    [
        ("gamma", {}, "unknown prior kind 'gamma'; valid kinds: uniform"),
        ("uniform", {"low": 0.0}, "needs low, high; missing high"),
        ("uniform", {"low": 1.0, "high": 1.0}, "needs low < high"),
        ("uniform", {"low": 0.0, "high": math.inf}, "high must be finite"),
        ("loguniform", {"low": 0.0, "high": 1.0}, "needs low > 0"),
        ("normal", {"mu": 0.0, "sigma": 0.0}, "sigma must be > 0"),
        ("halfnormal", {"sigma": -1.0}, "sigma must be > 0"),
        ("halfnormal", {"sigma": 1.0, "low": 0.0}, "unexpected low"),
        ("normal", {"mu": "0", "sigma": 1.0}, "mu must be a number"),
        ("normal", {"mu": True, "sigma": 1.0}, "mu must be a number"),
        ("exponential", {"mu": -1.0}, "mu \\(the mean\\) must be > 0"),
        ("truncnormal", {"mu": 0.0, "sigma": 1.0, "low": 2.0, "high": 1.0}, "low < high"),
    ],
)
def test_improper_priors_are_refused(kind, params, message):
    with pytest.raises(BadInput, match=message):
        Prior(kind, params)


# ---- TOML ---------------------------------------------------------------------------------------

NAMES = ["kd_R", "alpha", "ks", "F0_R", "psd_A", "psd_b", "psd_c", "sigma0"]


def _write(tmp_path, text: str):
    path = tmp_path / "priors.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_toml_overrides_some_priors_and_keeps_the_rest(tmp_path):
    path = _write(
        tmp_path,
        """
[priors.alpha]
kind = "loguniform"
low = 1e-3
high = 0.5

[priors.sigma0]
kind = "truncnormal"
mu = 0.05
sigma = 0.02
low = 0
high = inf
""",
    )
    ps = load_priors(path, NAMES)
    assert ps.names == tuple(NAMES)
    assert ps["alpha"].support == (1e-3, 0.5)
    assert ps["sigma0"].kind == "truncnormal" and ps["sigma0"].coordinate == "log"
    assert ps["ks"] == default_priors(["ks"])["ks"]
    # The overridden density is the one used: integrate the sampler density of alpha.
    total, _ = integrate.quad(lambda z: math.exp(float(ps["alpha"].logpdf_sampler(z))), -40.0, 40.0)
    assert total == pytest.approx(1.0, abs=1e-12)


def test_empty_toml_gives_the_defaults(tmp_path):
    ps = load_priors(_write(tmp_path, "# nothing\n"), NAMES)
    assert ps.to_dict() == default_priors(NAMES).to_dict()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[priors.alpha\nkind = 1", "is not valid TOML"),
        ('[priors.alfa]\nkind = "uniform"\nlow = 0\nhigh = 1', "unknown parameter 'alfa'.*kd_R"),
        (
            '[priors.eta]\nkind = "uniform"\nlow = 1\nhigh = 2',
            "'eta' \\(it is not sampled in this model\\); valid for this model: kd_R, alpha",
        ),
        ('[priors.alpha]\nkind = "weibull"', "unknown kind 'weibull'; valid kinds"),
        ("[priors.alpha]\nlow = 1", "missing 'kind'"),
        ('[priors.alpha]\nkind = "loguniform"\nlow = 1e-4', "missing high"),
        ('[priors.alpha]\nkind = "loguniform"\nlow = 0\nhigh = 1', "needs low > 0"),
        ('[priors.kd_R]\nkind = "uniform"\nlow = 1\nhigh = 0.5', "needs low < high"),
        ('[priors.sigma0]\nkind = "halfnormal"\nsigma = 0', "sigma must be > 0"),
        ('[priors.sigma0]\nkind = "halfnormal"\nscale = 1', "unexpected scale"),
        ('[priors.sigma0]\nkind = "halfnormal"\nsigma = "wide"', "sigma must be a number"),
        ('[priors.alpha]\nkind = "normal"\nmu = 0.1\nsigma = 0.1', "alpha needs > 0"),
        ('[priors.alpha]\nkind = "uniform"\nlow = 0\nhigh = 1', "alpha needs > 0"),
        ('[priors.F0_R]\nkind = "uniform"\nlow = 0\nhigh = 1.5', "F0_R needs <= 1"),
        ('[priors.kd_R]\nkind = "uniform"\nlow = -1\nhigh = 1', "kd_R needs >= 0"),
        ('[priors.psd_c]\nkind = "uniform"\nlow = 0\nhigh = 5', "psd_c needs > 0.0"),
        ("alpha = 3", "unknown top-level key 'alpha'"),
        ("[priors]\nalpha = 3", "must be a table"),
        ('[priors.alpha]\nkind = "loguniform"\nlow = nan\nhigh = 1', "low is NaN"),
    ],
)
def test_toml_errors_are_one_line_and_name_the_file(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(BadInput, match=message) as info:
        load_priors(path, NAMES)
    assert "\n" not in str(info.value)
    assert str(path) in str(info.value)


def test_toml_rayleigh_rice_keeps_c_above_one(tmp_path):
    path = _write(tmp_path, '[priors.psd_c]\nkind = "uniform"\nlow = 0.5\nhigh = 5')
    assert load_priors(path, NAMES)["psd_c"].support == (0.5, 5.0)
    with pytest.raises(BadInput, match="psd_c needs > 1.0 \\(rayleigh-rice\\)"):
        load_priors(path, NAMES, rayleigh_rice=True)


def test_unreadable_priors_files(tmp_path):
    with pytest.raises(BadInput, match="does not exist"):
        load_priors(tmp_path / "missing.toml", NAMES)
    with pytest.raises(BadInput, match="cannot read priors file"):
        load_priors(tmp_path, NAMES)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(BadInput, match="not UTF-8"):
        load_priors(binary, NAMES)


def test_prior_set_checks_its_names():
    p = Prior("uniform", {"low": 0.0, "high": 1.0})
    with pytest.raises(ValueError, match="missing"):
        PriorSet(["a", "b"], {"a": p})
    with pytest.raises(ValueError, match="duplicate"):
        PriorSet(["a", "a"], {"a": p})
    with pytest.raises(ValueError, match="last axis"):
        PriorSet(["a"], {"a": p}).log_prior(np.zeros((3, 2)))
