"""Posterior DataTrees: groups, NetCDF round trip, atomic writes, summaries and LOO on a toy model.

The toy model: y_i ~ Normal(mu, 1), i = 1..n, flat prior on mu, so the posterior is
Normal(ȳ, 1/n) and the exact leave-one-out predictive of y_i is Normal(ȳ_{-i}, 1 + 1/(n-1)).
"""

import json
import math

import numpy as np
import pytest
import xarray as xr
from scipy import stats

from bayesbrdf.core.errors import BadInput, WorkFailed
from bayesbrdf.inference import results
from bayesbrdf.inference.priors import Prior, PriorSet, default_priors
from bayesbrdf.inference.results import (
    build_run,
    loo_summary,
    pointwise_elpd,
    read_run,
    run_info,
    summarize,
    write_run,
)
from bayesbrdf.inference.sampling import SamplingResult, sample_ensembles

N_OBS = 30
RNG = np.random.default_rng(2024)
Y = RNG.normal(0.7, 1.0, N_OBS)
POST_MEAN, POST_SD = Y.mean(), 1 / math.sqrt(N_OBS)


def loglik(x: np.ndarray) -> np.ndarray:
    """Pointwise log likelihood, (S, P) -> (S, n)."""
    return stats.norm.logpdf(Y[None, :], loc=x[:, :1], scale=1.0)


def exact_draws_result(n_chain=16, n_draw=250, seed=0) -> SamplingResult:
    """A SamplingResult holding exact posterior draws of (mu, log s) with s ~ halfnormal."""
    rng = np.random.default_rng(seed)
    mu = rng.normal(POST_MEAN, POST_SD, size=(n_chain, n_draw))
    log_s = np.log(np.abs(rng.normal(0.0, 0.1, size=(n_chain, n_draw))))
    return SamplingResult(
        chains=np.stack([mu, log_s], axis=-1),
        lp=rng.normal(size=(n_chain, n_draw)),
        ensemble=np.repeat(np.arange(4), n_chain // 4),
        n_steps=1000,
        burn=200,
        thin=3,
        tau=np.array([4.0, math.inf]),
        converged=True,
        diagnostics={"parameters": {"mu": {"ess_bulk": 1234.0, "tau": math.inf}}},
        wall_s=1.5,
        acceptance=np.linspace(0.2, 0.4, n_chain),
        names=("mu", "sigma0"),
        seed=7,
    )


# identity coordinates for the first, log for the second
PRIORS = PriorSet(
    ["mu", "sigma0"],
    {"mu": Prior("normal", {"mu": 0.0, "sigma": 10.0}), **default_priors(["sigma0"]).priors},
)


def build(result=None, **kw):
    args = dict(
        names=["mu", "sigma0"],
        to_natural=PRIORS.from_unconstrained,
        observed={"y": (("obs",), Y)},
        constant={"mask": np.ones(N_OBS, dtype=bool), "grid": (("obs",), np.arange(N_OBS))},
        log_likelihood_fn=loglik,
        derived=lambda x: {"mu_squared": x[:, 0] ** 2},
        attrs={"model": {"name": "toy", "priors": PRIORS.to_dict()}, "seed": 7, "quick": True},
    )
    args.update(kw)
    return build_run(result or exact_draws_result(), **args)


@pytest.fixture(scope="module")
def run():
    return build()


def test_groups_dims_and_natural_units(run):
    assert set(run.children) == {
        "posterior",
        "sample_stats",
        "observed_data",
        "constant_data",
        "log_likelihood",
    }
    post = run["posterior"]
    assert post["mu"].dims == ("chain", "draw") and post.sizes == {"chain": 16, "draw": 250}
    np.testing.assert_array_equal(post["ensemble"].values, np.repeat(np.arange(4), 4))
    res = exact_draws_result()
    np.testing.assert_array_equal(post["mu"].values, res.chains[..., 0])
    np.testing.assert_allclose(post["sigma0"].values, np.exp(res.chains[..., 1]), rtol=1e-15)
    np.testing.assert_allclose(post["mu_squared"].values, res.chains[..., 0] ** 2)
    assert run["sample_stats"]["lp"].dims == ("chain", "draw")
    np.testing.assert_array_equal(run["sample_stats"]["acceptance"].values, res.acceptance)
    np.testing.assert_array_equal(run["observed_data"]["y"].values, Y)


def test_log_likelihood_is_thinned_float32_and_traceable(run):
    ll = run["log_likelihood"]["y"]
    assert ll.dtype == np.float32
    assert ll.dims == ("chain", "draw", "obs")
    assert ll.shape == (1, 500, N_OBS)
    src_c = run["log_likelihood"]["source_chain"].values
    src_d = run["log_likelihood"]["source_draw"].values
    assert len(set(zip(src_c, src_d, strict=True))) == 500  # distinct draws
    assert set(src_c) == set(range(16))  # spread over every walker
    mu = run["posterior"]["mu"].values[src_c, src_d]
    expected = stats.norm.logpdf(Y[None, :], loc=mu[:, None])
    np.testing.assert_allclose(ll.values[0], expected, rtol=1e-6)


def test_small_runs_keep_every_draw_for_loo():
    dt = build(exact_draws_result(n_chain=4, n_draw=20))
    assert dt["log_likelihood"].sizes["draw"] == 80


def test_loo_recovers_the_exact_leave_one_out_elpd(run):
    loo_sd = math.sqrt(1 + 1 / (N_OBS - 1))
    loo_mean = (Y.sum() - Y) / (N_OBS - 1)
    exact_i = stats.norm.logpdf(Y, loc=loo_mean, scale=loo_sd)
    s = loo_summary(run)
    assert s["elpd"] == pytest.approx(exact_i.sum(), abs=0.3)
    assert s["se"] == pytest.approx(math.sqrt(N_OBS * exact_i.var()), rel=0.05)
    assert 0.5 < s["p_loo"] < 1.5  # one effective parameter
    assert s["n_high_k"] == 0 and s["reliable"] is True
    assert s["pareto_k_max"] < s["k_threshold"] == pytest.approx(1 - 1 / math.log10(500))
    assert (s["n_draws"], s["n_obs"]) == (500, N_OBS)
    elpd_i = pointwise_elpd(run)
    assert elpd_i.shape == (N_OBS,) and elpd_i.dtype == np.float64
    np.testing.assert_allclose(elpd_i, exact_i, atol=0.03)
    assert elpd_i.sum() == pytest.approx(s["elpd"])


def test_plain_arviz_loo_runs_on_the_group(run):
    import arviz_stats

    res = arviz_stats.loo(run)
    assert res.n_samples == 500 and res.n_data_points == N_OBS
    assert math.isfinite(res.elpd)


def test_loo_flags_an_influential_observation():
    """One outlier 15 sd away makes importance sampling unreliable for it."""
    y_bad = Y.copy()
    y_bad[0] = 15.0
    mean, sd = y_bad.mean(), 1 / math.sqrt(N_OBS)
    rng = np.random.default_rng(3)
    res = exact_draws_result()
    res.chains[..., 0] = rng.normal(mean, sd, size=res.chains.shape[:2])
    dt = build(
        res,
        observed={"y": (("obs",), y_bad)},
        log_likelihood_fn=lambda x: stats.norm.logpdf(y_bad[None, :], loc=x[:, :1]),
    )
    s = loo_summary(dt)
    assert s["pareto_k_max"] > 0.7 and s["n_high_k"] >= 1 and s["reliable"] is False


def test_summary_hdi_and_diagnostics_match_the_known_posterior(run):
    s = summarize(run, ["mu", "sigma0"])
    mu = s["mu"]
    assert set(mu) == {
        "mean",
        "sd",
        "hdi_low",
        "hdi_high",
        "ess_bulk",
        "ess_tail",
        "r_hat",
        "nested_r_hat",
    }
    draws = run["posterior"]["mu"].values
    assert mu["mean"] == pytest.approx(draws.mean()) and mu["sd"] == pytest.approx(
        draws.std(ddof=1)
    )
    # 94 % HDI of a normal: mean ± 1.8808 sd (of the draws, to leave out their own noise).
    half = stats.norm.ppf(0.97) * draws.std()
    assert mu["hdi_low"] == pytest.approx(draws.mean() - half, abs=0.1 * POST_SD)
    assert mu["hdi_high"] == pytest.approx(draws.mean() + half, abs=0.1 * POST_SD)
    inside = np.mean((draws >= mu["hdi_low"]) & (draws <= mu["hdi_high"]))
    assert inside == pytest.approx(0.94, abs=0.002)
    assert mu["ess_bulk"] == pytest.approx(4000, rel=0.15)
    assert abs(mu["r_hat"] - 1) < 0.01 and abs(mu["nested_r_hat"] - 1) < 0.005
    # sigma0 ~ halfnormal(0.1): the HDI of a half-normal starts at 0.
    assert s["sigma0"]["hdi_low"] < 0.005
    assert s["sigma0"]["hdi_high"] == pytest.approx(0.1 * stats.norm.ppf(0.97), rel=0.05)
    assert set(summarize(run)) == {"mu", "sigma0", "mu_squared"}
    with pytest.raises(BadInput, match="no scalar posterior variable 'alpha'.*available: mu"):
        summarize(run, ["alpha"])


def test_write_read_round_trip_opens_everywhere(tmp_path, run):
    import arviz_base

    path = write_run(tmp_path / "run.nc", run)
    assert path.is_file()
    with xr.open_datatree(path) as plain:
        np.testing.assert_array_equal(plain["posterior"]["mu"].values, run["posterior"]["mu"])
    az = arviz_base.convert_to_datatree(str(path))
    assert "posterior" in az.children
    az.close()
    back = read_run(path)
    xr.testing.assert_identical(back["posterior"].to_dataset(), run["posterior"].to_dataset())
    np.testing.assert_array_equal(back["log_likelihood"]["y"], run["log_likelihood"]["y"])
    assert back["constant_data"]["mask"].dtype == bool
    info = run_info(back)
    assert info[results.RUN_MARKER] == "0.1.0"
    assert info["model"]["name"] == "toy" and info["seed"] == 7 and info["quick"] == 1
    assert info["model"]["priors"]["sigma0"]["kind"] == "halfnormal"
    assert info["sampling"]["converged"] is True and info["sampling"]["burn"] == 200
    assert info["sampling"]["tau"]["sigma0"] is None  # inf is not JSON: stored as null
    json.dumps(info, allow_nan=False)
    assert summarize(back) == summarize(run)
    assert loo_summary(back) == loo_summary(run)


def test_failed_write_leaves_no_file_and_keeps_the_previous_one(tmp_path, run, monkeypatch):
    path = tmp_path / "run.nc"

    def broken(self, filepath, **kwargs):
        with open(filepath, "wb") as f:
            f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(xr.DataTree, "to_netcdf", broken)
    with pytest.raises(OSError, match="disk full"):
        write_run(path, run)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    write_run(path, run)
    before = path.read_bytes()
    monkeypatch.setattr(xr.DataTree, "to_netcdf", broken)
    with pytest.raises(OSError):
        write_run(path, run)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.nc"]


def test_read_run_refuses_missing_unreadable_and_foreign_files(tmp_path):
    with pytest.raises(BadInput, match="does not exist"):
        read_run(tmp_path / "nothing.nc")
    with pytest.raises(BadInput, match="is not a file"):
        read_run(tmp_path)
    junk = tmp_path / "junk.nc"
    junk.write_bytes(b"this is not netcdf")
    with pytest.raises(BadInput, match="cannot read run file") as info:
        read_run(junk)
    assert "\n" not in str(info.value)
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"x": ("t", np.arange(3.0))}).to_netcdf(foreign, engine="h5netcdf")
    with pytest.raises(BadInput, match="not a bayesbrdf run \\(no 'bayesbrdf_version'"):
        read_run(foreign)
    with pytest.raises(BadInput, match="directory .* does not exist"):
        write_run(tmp_path / "missing" / "run.nc", xr.DataTree())


def test_non_finite_values_never_pass_silently():
    res = exact_draws_result()
    with pytest.raises(WorkFailed, match="log likelihood is NaN or infinite at 15000 of 15000"):
        build(res, log_likelihood_fn=lambda x: np.full((x.shape[0], N_OBS), np.nan))
    with pytest.raises(WorkFailed, match="derived quantity 'bad' is NaN"):
        build(res, derived=lambda x: {"bad": np.where(x[:, 0] > 0.7, np.nan, 1.0)})
    y_nan = Y.copy()
    y_nan[3] = np.nan
    with pytest.raises(WorkFailed, match="observed 'y' has NaN"):
        build(res, observed={"y": (("obs",), y_nan)})
    broken = exact_draws_result()
    broken.chains[0, 0, 0] = np.nan
    with pytest.raises(WorkFailed, match="1 posterior values are NaN"):
        build(broken)
    with pytest.raises(ValueError, match="expected \\(500, 30\\)"):
        build(res, log_likelihood_fn=lambda x: loglik(x)[:, :5])
    with pytest.raises(ValueError, match="clashes"):
        build(res, derived=lambda x: {"mu": x[:, 0]})


def test_end_to_end_from_the_sampler(tmp_path):
    """Sample the toy posterior with emcee, save, read back, summarise and run LOO."""
    priors = default_priors(["sigma0"])  # stands in for a positive parameter

    # Target: mu | y ~ Normal(ȳ, 1/n) sampled through a log coordinate on a shifted mu.
    def log_prob(z):
        mu = z[:, 0]
        return stats.norm.logpdf(mu, POST_MEAN, POST_SD) + priors.log_prior(z[:, 1:])

    rng = np.random.default_rng(5)
    centres = np.column_stack([POST_MEAN + rng.normal(size=4) * POST_SD, np.log([0.05] * 4)])
    starts = centres[:, None, :] + 1e-3 * rng.normal(size=(4, 12, 2))
    res = sample_ensembles(log_prob, starts, seed=9, max_steps=2000, chunk=100, names=["mu", "s"])
    assert res.converged

    def to_natural(z):
        return np.concatenate([z[..., :1], priors.from_unconstrained(z[..., 1:])], axis=-1)

    dt = build_run(
        res,
        names=["mu", "sigma0"],
        to_natural=to_natural,
        observed={"y": Y},
        constant={},
        log_likelihood_fn=loglik,
        attrs={"seed": 9},
    )
    assert dt["log_likelihood"]["y"].dims == ("chain", "draw", "y_dim_0")
    path = write_run(tmp_path / "fit.nc", dt)
    back = read_run(path)
    s = summarize(back, ["mu", "sigma0"])
    assert s["mu"]["mean"] == pytest.approx(POST_MEAN, abs=4 * POST_SD / math.sqrt(400))
    assert s["mu"]["sd"] == pytest.approx(POST_SD, rel=0.1)
    assert s["sigma0"]["mean"] == pytest.approx(0.1 * math.sqrt(2 / math.pi), rel=0.1)
    assert s["mu"]["nested_r_hat"] <= 1.01
    assert run_info(back)["sampling"]["converged"] is True
    assert loo_summary(back)["reliable"] is True


def test_multi_dimensional_observations_keep_their_dims_and_c_order(run):
    dt = build(observed={"y": (("cell", "channel"), Y.reshape(10, 3))})
    assert dt["log_likelihood"]["y"].dims == ("chain", "draw", "cell", "channel")
    np.testing.assert_array_equal(
        dt["log_likelihood"]["y"].values.reshape(1, 500, N_OBS), run["log_likelihood"]["y"].values
    )
    np.testing.assert_allclose(pointwise_elpd(dt), pointwise_elpd(run), rtol=1e-12)
    assert dt["constant_data"]["grid"].dims == ("obs",)
    assert dt["constant_data"]["mask"].dims == ("mask_dim_0",)
