"""``bayesbrdf bench peers``: the baselines' model is bayesbrdf's, lmfit is optional (cheap
checks; the full comparison is a benchmark, not a test)."""

import sys

import numpy as np
import pytest

from bayesbrdf.bench.peers import (
    NumpyModel,
    _plan_difference,
    kept_draws,
    least_squares_fit,
    lmfit_emcee_fit,
)
from bayesbrdf.core.errors import BadInput
from bayesbrdf.io.synthetic import PRESETS, synthetic_table
from bayesbrdf.reduction import reduce_table

PRESET = PRESETS["metal-diffraction"]
NAMES = PRESET.spec.parameter_names
TRUTH = {n: float(PRESET.parameters[n]) for n in NAMES}


@pytest.fixture(scope="module")
def problem():
    reduced = reduce_table(synthetic_table("metal-diffraction"))
    return reduced, NumpyModel(reduced, PRESET.spec.wavelengths)


def test_numpy_baseline_is_the_compiled_plan(problem):
    reduced, model = problem
    assert _plan_difference(model, reduced, PRESET.spec, TRUTH) < 1e-6
    assert model.n_obs == int(model.mask.sum()) > 10_000
    r = model.residual(TRUTH)
    assert r.shape == (model.n_obs,) and np.all(np.isfinite(r))
    assert np.sqrt(np.mean(r**2)) < 0.01  # the truth fits its own data (2 % per-bin noise)


def test_least_squares_reaches_the_truth_from_the_generic_start(problem):
    _, model = problem
    ls = least_squares_fit(model, NAMES, TRUTH)
    assert ls["wall_s"] > 0 and ls["status"] > 0
    assert ls["recovered"], ls["parameters"]


def test_lmfit_emcee_runs_on_the_numpy_residual(problem):
    pytest.importorskip("lmfit")
    _, model = problem
    out = lmfit_emcee_fit(model, TRUTH, 0.003, TRUTH, walkers=26, steps=12, seed=1)
    assert out["method"] == "lmfit_emcee" and out["n_steps"] == 12 and out["walkers"] == 26
    assert set(out["parameters"]) == set(NAMES)
    for p in out["parameters"].values():
        assert p["sd"] >= 0 and "ess_per_s" in p


def test_missing_lmfit_is_a_clear_bad_input(monkeypatch):
    monkeypatch.setitem(sys.modules, "lmfit", None)  # import lmfit -> ImportError
    with pytest.raises(BadInput, match="pip install lmfit"):
        lmfit_emcee_fit(None, TRUTH, 0.01, TRUTH, walkers=26, steps=10, seed=0)


def test_kept_draws_follow_the_samplers_rule(monkeypatch):
    rng = np.random.default_rng(0)
    n, w, rho = 2000, 8, 0.9  # AR(1): tau = (1 + rho) / (1 - rho) = 19
    x = np.zeros((n, w, 2))
    for t in range(1, n):
        x[t] = rho * x[t - 1] + rng.standard_normal((w, 2))
    draws, burn, thin, tau = kept_draws(x)
    assert np.all((tau > 10) & (tau < 35))
    assert burn == int(np.ceil(5 * tau.max())) and thin == max(1, int(tau.min() // 2))
    assert draws.shape == (w, len(range(burn, n, thin)), 2)
    from bayesbrdf.inference import diagnostics

    monkeypatch.setattr(diagnostics, "integrated_time", lambda c: np.full(2, 50.0))
    short, burn_s, thin_s, _ = kept_draws(x[:100])  # shorter than 5 tau: half the chain
    assert (burn_s, thin_s) == (50, 25) and short.shape == (w, 2, 2)
