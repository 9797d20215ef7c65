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


@pytest.mark.parametrize(
    ("steps", "default", "other"),
    [(1000, "surrogate", "de-stretch"), (150, "de-stretch", "surrogate")],
)
def test_the_default_moves_are_measured_beside_the_other_set(
    monkeypatch, tmp_path, steps, default, other
):
    """The headline ratio is the default settings' (auto moves); the other set runs beside."""
    import bayesbrdf.bench.peers as peers
    from bayesbrdf.cli.bench import peers_text

    def scored(method, ess):
        p = {n: {"truth": 1.0, "estimate": 1.0, "sd": 0.1, "z": 0.0, "ess_bulk": ess,
                 "ess_per_s": ess} for n in NAMES}  # fmt: skip
        return {"method": method, "parameters": p, "wall_s": 1.0, "sampling_s": 0.5,
                "min_ess_per_s": ess, "min_ess_per_cpu_s": ess, "post_error": 0.0,
                "recovered": True, "x": {}, "sigma": 0.01}  # fmt: skip

    calls = []

    def fake_fit(table, spec, truth, *, moves="auto", dominance=True, **kw):
        calls.append((moves, dominance))
        ran = default if moves == "auto" else moves
        return scored(f"bayesbrdf_fit_{moves}", 40.0 if ran == "surrogate" else 4.0)

    monkeypatch.setattr(peers, "least_squares_fit", lambda *a, **k: scored("ls", 1.0))
    monkeypatch.setattr(peers, "lmfit_emcee_fit", lambda *a, **k: scored("lmfit_emcee", 2.0))
    monkeypatch.setattr(peers, "bayesbrdf_fit", fake_fit)
    r = peers.bench_peers(steps=steps, out=tmp_path)
    assert calls == [("auto", True), ("auto", False), (other, True)]
    assert r["workload"]["moves"] == default and r[default.replace("-", "_")] is None
    fast, slow = 40.0 / 2.0, 4.0 / 2.0
    assert r["ess_per_s_ratio_vs_lmfit"] == (fast if default == "surrogate" else slow)
    assert r[other.replace("-", "_")]["ess_per_s_ratio_vs_lmfit"] == (
        slow if default == "surrogate" else fast
    )
    assert r["target_met"] is (default == "surrogate")
    text = peers_text(r)
    assert f"default settings, {default} moves" in text and f"with --moves {other}" in text
    header = (tmp_path / "peers.csv").read_text()
    assert f"{default} moves" in header and f"with --moves {other}" in header
