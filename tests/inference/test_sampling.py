"""The emcee driver on toy targets: recovery, convergence verdicts, reproducibility, resume."""

import math

import h5py
import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput, WorkFailed
from bayesbrdf.inference.sampling import BACKEND_MARKER, MOVES, sample_ensembles

MEAN = np.array([1.0, -2.0])
COV = np.array([[1.0, 1.6], [1.6, 4.0]])  # sd 1 and 2, correlation 0.8
PREC = np.linalg.inv(COV)


def gaussian(z: np.ndarray) -> np.ndarray:
    d = z - MEAN
    return -0.5 * np.einsum("wi,ij,wj->w", d, PREC, d)


def _starts(k=4, w=16, spread=3.0, seed=1):
    """Overdispersed ensemble centres, walkers in a small ball around each."""
    rng = np.random.default_rng(seed)
    centres = MEAN + spread * rng.normal(size=(k, 2)) * np.sqrt(np.diag(COV))
    return centres[:, None, :] + 1e-3 * rng.normal(size=(k, w, 2))


@pytest.fixture(scope="module")
def converged_run():
    return sample_ensembles(
        gaussian, _starts(), seed=3, max_steps=3000, chunk=100, names=["a", "b"]
    )


def test_correlated_gaussian_is_recovered_and_converged(converged_run):
    r = converged_run
    assert r.converged is True
    assert r.chains.shape[0] == 64 and r.chains.shape[2] == 2
    assert r.lp.shape == r.chains.shape[:2]
    np.testing.assert_array_equal(r.ensemble, np.repeat(np.arange(4), 16))
    x = r.chains.reshape(-1, 2)
    ess = np.array([r.diagnostics["parameters"][n]["ess_bulk"] for n in "ab"])
    assert np.all(ess >= 400)
    mcse = np.sqrt(np.diag(COV) / ess)
    assert np.all(np.abs(x.mean(axis=0) - MEAN) < 4 * mcse)
    np.testing.assert_allclose(np.cov(x.T), COV, rtol=0.12, atol=0.05)
    assert np.corrcoef(x.T)[0, 1] == pytest.approx(0.8, abs=0.03)
    # The bookkeeping rules of the driver.
    assert r.burn >= 5 * np.max(r.tau)
    assert r.thin == max(1, int(np.min(r.tau) // 2))
    assert r.chains.shape[1] == len(range(r.burn, r.n_steps, r.thin))
    assert r.n_steps % 100 == 0 and r.n_steps < 3000
    assert r.diagnostics["max_nested_rhat"] <= 1.01
    np.testing.assert_allclose(r.lp, gaussian(r.chains.reshape(-1, 2)).reshape(r.lp.shape))
    assert np.all((r.acceptance > 0.1) & (r.acceptance < 0.9))
    meta = r.to_dict()
    assert meta["converged"] is True and meta["tau"].keys() == {"a", "b"}
    assert meta["moves"] == [["DEMove", 0.8], ["StretchMove", 0.2]]


def test_tiny_max_steps_is_not_converged():
    r = sample_ensembles(gaussian, _starts(), seed=3, max_steps=30, chunk=100)
    assert r.converged is False
    assert r.n_steps == 30
    assert r.chains.shape[1] >= 1


def test_unmixed_ensembles_are_never_called_converged():
    """Two modes 40 sd apart: ensembles started in different modes cannot mix (DE moves stay
    inside an ensemble), so nested R-hat must fail however long the run."""

    def bimodal(z):
        a = -0.5 * np.sum((z - 20.0) ** 2, axis=1)
        b = -0.5 * np.sum((z + 20.0) ** 2, axis=1)
        return np.logaddexp(a, b)

    rng = np.random.default_rng(2)
    centres = np.array([[20.0, 20.0], [20.0, 20.0], [-20.0, -20.0], [-20.0, -20.0]])
    starts = centres[:, None, :] + 0.1 * rng.normal(size=(4, 16, 2))
    r = sample_ensembles(bimodal, starts, seed=0, max_steps=300, chunk=150)
    assert r.converged is False
    assert r.n_steps == 300
    assert r.diagnostics["max_nested_rhat"] > 2
    # Half the walkers in each mode, as in the target: only the between-ensemble check sees it.
    x = r.chains.reshape(-1, 2)
    assert np.mean(x[:, 0] > 0) == pytest.approx(0.5)


def test_same_seed_gives_bitwise_identical_draws_and_another_seed_does_not():
    a = sample_ensembles(gaussian, _starts(k=2, w=8), seed=11, max_steps=120, chunk=50)
    b = sample_ensembles(gaussian, _starts(k=2, w=8), seed=11, max_steps=120, chunk=50)
    c = sample_ensembles(gaussian, _starts(k=2, w=8), seed=12, max_steps=120, chunk=50)
    np.testing.assert_array_equal(a.chains, b.chains)
    np.testing.assert_array_equal(a.lp, b.lp)
    np.testing.assert_array_equal(a.acceptance, b.acceptance)
    assert (a.burn, a.thin, a.n_steps) == (b.burn, b.thin, b.n_steps)
    assert a.chains.shape != c.chains.shape or not np.array_equal(a.chains, c.chains)
    # Each ensemble has its own random stream: two ensembles with equal starts still differ.
    twin = _starts(k=2, w=8)
    twin[1] = twin[0]
    t = sample_ensembles(gaussian, twin, seed=11, max_steps=20, chunk=20)
    assert not np.array_equal(t.chains[:8], t.chains[8:])


def test_numpy_global_random_state_is_neither_used_nor_changed():
    np.random.seed(0)
    before = np.random.get_state()[1].copy()
    a = sample_ensembles(gaussian, _starts(k=2, w=8), seed=5, max_steps=40, chunk=40)
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    np.random.seed(99)
    b = sample_ensembles(gaussian, _starts(k=2, w=8), seed=5, max_steps=40, chunk=40)
    np.testing.assert_array_equal(a.chains, b.chains)


def test_resumed_run_is_bitwise_identical_to_an_uninterrupted_one(tmp_path):
    starts = _starts(k=2, w=8)
    settings = dict(seed=21, chunk=40, min_ess=1e9)  # never converges: both run to the cap
    full = sample_ensembles(gaussian, starts, max_steps=150, **settings)
    path = tmp_path / "run.h5"
    first = sample_ensembles(gaussian, starts, max_steps=70, backend=path, **settings)
    assert first.n_steps == 70 and first.converged is False
    with h5py.File(path, "r") as f:
        assert f.attrs[BACKEND_MARKER] == 1
        assert sorted(f) == ["ensemble_0", "ensemble_1"]
        assert f["ensemble_0"].attrs["iteration"] == 70
    resumed = sample_ensembles(
        gaussian, starts, max_steps=150, backend=path, resume=True, **settings
    )
    assert resumed.n_steps == full.n_steps == 150
    assert (resumed.burn, resumed.thin) == (full.burn, full.thin)
    np.testing.assert_array_equal(resumed.chains, full.chains)
    np.testing.assert_array_equal(resumed.lp, full.lp)
    np.testing.assert_array_equal(resumed.acceptance, full.acceptance)
    # Resuming a finished run to the same cap adds nothing and gives the same answer.
    again = sample_ensembles(gaussian, starts, max_steps=150, backend=path, resume=True, **settings)
    np.testing.assert_array_equal(again.chains, full.chains)


def test_run_interrupted_mid_chunk_resumes_bitwise_identically(tmp_path, capsys):
    """An exception in the middle of a chunk stops every ensemble there and loses nothing."""
    starts = _starts(k=2, w=8)
    settings = dict(seed=4, chunk=30, min_ess=1e9)
    full = sample_ensembles(gaussian, starts, max_steps=100, **settings)

    calls = {"n": 0}

    def interrupted(z):
        calls["n"] += 1
        if calls["n"] > 150:  # one call per half-step of both ensembles: in chunk 3
            raise RuntimeError("interrupted")
        return gaussian(z)

    path = tmp_path / "run.h5"
    with pytest.raises(RuntimeError, match="interrupted"):
        sample_ensembles(interrupted, starts, max_steps=100, backend=path, **settings)
    assert capsys.readouterr().out == ""  # emcee's wrapper would print the walkers
    with h5py.File(path, "r") as f:
        steps = [int(f[g].attrs["iteration"]) for g in ("ensemble_0", "ensemble_1")]
    assert steps[0] == steps[1] and 60 < steps[0] < 90
    resumed = sample_ensembles(
        gaussian, starts, max_steps=100, backend=path, resume=True, **settings
    )
    np.testing.assert_array_equal(resumed.chains, full.chains)
    np.testing.assert_array_equal(resumed.acceptance, full.acceptance)


@pytest.mark.parametrize("nth", [3, 5, 6], ids=["first-flush", "ensemble-0", "ensemble-1"])
def test_a_flush_stopped_before_its_iteration_resumes_bitwise(tmp_path, monkeypatch, nth):
    """Everything of a chunk written but ``iteration``: the worst a kill inside a flush leaves
    (emcee's acceptance counts and RNG state one chunk ahead). The resumed run takes the state
    of the step ``iteration`` names from its checkpoint slot and ends bitwise as an uninterrupted
    run. ``iteration`` is set twice when the groups are made, then once per ensemble and flush:
    the 3rd set is ensemble 0's first flush, the 5th and 6th the second flush of each."""
    starts = _starts(k=2, w=8)
    settings = dict(seed=4, chunk=30, min_ess=1e9)
    full = sample_ensembles(gaussian, starts, max_steps=100, **settings)
    path = tmp_path / "run.h5"
    original = h5py.AttributeManager.__setitem__
    count = {"n": 0}

    def stopped(self, name, value):
        if name == "iteration":
            count["n"] += 1
            if count["n"] == nth:
                raise RuntimeError("killed inside a flush")
        original(self, name, value)

    monkeypatch.setattr(h5py.AttributeManager, "__setitem__", stopped)
    with pytest.raises(RuntimeError, match="killed inside a flush"):
        sample_ensembles(gaussian, starts, max_steps=100, backend=path, **settings)
    monkeypatch.setattr(h5py.AttributeManager, "__setitem__", original)
    with h5py.File(path, "r") as f:
        g = f["ensemble_0" if nth != 6 else "ensemble_1"]
        behind = int(g.attrs["iteration"])
        assert g["chain"].shape[0] > behind  # the chunk's chain made it to the file, not its step
    resumed = sample_ensembles(
        gaussian, starts, max_steps=100, backend=path, resume=True, **settings
    )
    np.testing.assert_array_equal(resumed.chains, full.chains)
    np.testing.assert_array_equal(resumed.acceptance, full.acceptance)


def test_ensembles_share_each_call_and_keep_the_chains_they_have_alone():
    """K ensembles make one log_prob call per half-step (K·W/2 walkers), and each chain is
    bitwise the one plain emcee gives that ensemble alone with the same seed and moves."""
    import emcee

    k, w, steps = 3, 8, 40
    starts = _starts(k=k, w=w)
    sizes = []

    def counted(z):
        sizes.append(len(z))
        return gaussian(z)

    run = sample_ensembles(counted, starts, seed=9, max_steps=steps, chunk=steps, min_ess=1e9)
    # The starts are checked ensemble by ensemble; then one call for all initial states, and
    # one per half-step.
    assert sizes == [w] * k + [k * w] + [k * w // 2] * (2 * steps)
    for e, child in enumerate(np.random.SeedSequence(9).spawn(k)):
        moves = [(getattr(emcee.moves, name)(), weight) for name, weight in MOVES]
        alone = emcee.EnsembleSampler(w, 2, gaussian, moves=moves, vectorize=True)
        alone.random_state = np.random.RandomState(np.random.MT19937(child)).get_state()
        alone.run_mcmc(starts[e], steps, progress=False)
        kept = np.swapaxes(alone.get_chain()[run.burn :: run.thin], 0, 1)
        np.testing.assert_array_equal(run.chains[e * w : (e + 1) * w], kept)


def test_backend_file_is_readable_by_stock_emcee(tmp_path):
    import emcee

    path = tmp_path / "run.h5"
    r = sample_ensembles(gaussian, _starts(k=2, w=8), seed=3, max_steps=50, chunk=20, backend=path)
    stock = emcee.backends.HDFBackend(str(path), name="ensemble_1", read_only=True)
    assert stock.iteration == 50 and stock.shape == (8, 2)
    chain = stock.get_chain()  # (steps, walkers, P)
    np.testing.assert_array_equal(chain[r.burn :: r.thin], np.swapaxes(r.chains[8:], 0, 1))
    np.testing.assert_array_equal(stock.get_log_prob()[r.burn :: r.thin], r.lp[8:].T)
    np.testing.assert_allclose(stock.accepted / 50, r.acceptance[8:])
    assert stock.random_state[0] == "MT19937"


def test_resume_refuses_missing_foreign_and_mismatched_backends(tmp_path):
    starts = _starts(k=2, w=8)
    with pytest.raises(BadInput, match="does not exist"):
        sample_ensembles(
            gaussian, starts, seed=1, max_steps=10, backend=tmp_path / "x.h5", resume=True
        )
    with pytest.raises(BadInput, match="needs a backend"):
        sample_ensembles(gaussian, starts, seed=1, max_steps=10, resume=True)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.attrs["something"] = 1
    with pytest.raises(BadInput, match="not a bayesbrdf sampling backend"):
        sample_ensembles(gaussian, starts, seed=1, max_steps=10, backend=foreign, resume=True)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(BadInput, match="not a readable HDF5 file"):
        sample_ensembles(gaussian, starts, seed=1, max_steps=10, backend=junk, resume=True)
    path = tmp_path / "run.h5"
    sample_ensembles(gaussian, starts, seed=1, max_steps=10, chunk=10, backend=path)
    with pytest.raises(BadInput, match="seed = 1, this run has seed = 2"):
        sample_ensembles(gaussian, starts, seed=2, max_steps=20, backend=path, resume=True)
    with pytest.raises(BadInput, match="n_walkers"):
        sample_ensembles(
            gaussian, _starts(k=2, w=10), seed=1, max_steps=20, backend=path, resume=True
        )


def test_bad_starts_and_settings():
    starts = _starts(k=2, w=8)
    with pytest.raises(BadInput, match="at least 2 ensembles"):
        sample_ensembles(gaussian, starts[:1], seed=0, max_steps=10)
    with pytest.raises(BadInput, match="at least 2P = 4 walkers"):
        sample_ensembles(gaussian, starts[:, :3], seed=0, max_steps=10)
    with pytest.raises(BadInput, match="\\(ensembles, walkers, parameters\\)"):
        sample_ensembles(gaussian, starts[0], seed=0, max_steps=10)
    with pytest.raises(BadInput, match="seed must be"):
        sample_ensembles(gaussian, starts, seed=-1, max_steps=10)

    def half_plane(z):
        return np.where(z[:, 0] > 0, gaussian(z), -np.inf)

    outside = starts.copy()
    outside[:, :, 0] = np.abs(outside[:, :, 0]) + 0.1
    outside[1, 3, 0] = -1.0
    with pytest.raises(BadInput, match="ensemble 1, walker 3 has log posterior -inf"):
        sample_ensembles(half_plane, outside, seed=0, max_steps=10)
    collapsed = np.repeat(starts[:, :1], 8, axis=1)
    with pytest.raises(BadInput, match="not linearly independent"):
        sample_ensembles(gaussian, collapsed, seed=0, max_steps=10)


def test_nan_from_log_prob_stops_the_run():
    def sometimes_nan(z):
        lp = gaussian(z)
        return np.where(z[:, 0] > 4.0, np.nan, lp)

    with pytest.raises(WorkFailed, match="log_prob returned nan at .* it must be finite or -inf"):
        sample_ensembles(sometimes_nan, _starts(k=2, w=8), seed=0, max_steps=2000)


def test_wrong_log_prob_shape_stops_the_run():
    with pytest.raises(WorkFailed, match="one value per row"):
        sample_ensembles(lambda z: gaussian(z)[:, None], _starts(k=2, w=8), seed=0, max_steps=5)


def test_progress_bar_goes_to_stderr(capsys):
    r = sample_ensembles(gaussian, _starts(k=2, w=8), seed=0, max_steps=20, chunk=10, progress=True)
    assert r.n_steps == 20
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "20/20" in captured.err
    sample_ensembles(gaussian, _starts(k=2, w=8), seed=0, max_steps=20, chunk=10)
    assert capsys.readouterr().err == ""


def test_check_points_fall_on_multiples_of_chunk():
    r = sample_ensembles(gaussian, _starts(), seed=3, max_steps=3000, chunk=70)
    assert r.converged and r.n_steps % 70 == 0
    assert math.isfinite(r.wall_s) and r.wall_s > 0


@pytest.mark.parametrize("max_steps", [1, 2, 3, 5])
def test_very_short_runs_return_draws_and_are_not_converged(max_steps):
    r = sample_ensembles(gaussian, _starts(k=2, w=6), seed=1, max_steps=max_steps, chunk=3)
    assert r.n_steps == max_steps and r.converged is False
    assert r.chains.shape[0] == 12 and r.chains.shape[1] >= 1
    assert 0 <= r.burn < max_steps


# ---- moves="surrogate" (bayesbrdf.inference.moves) --------------------------------------------
TAU_S = 0.3  # σ ~ HalfNormal(0.3), sampled as s = log σ


def gaussian_and_scale(z: np.ndarray) -> np.ndarray:
    """The correlated Gaussian in z[:, :2] times a half-normal σ in ``s = z[:, 2] = log σ``
    (density of s: σ · p(σ), non-Gaussian): E[σ] = τ √(2/π), E[σ²] = τ²."""
    s = z[:, 2]
    return gaussian(z[:, :2]) + s - np.exp(2.0 * s) / (2.0 * TAU_S**2)


def _starts3(k=4, w=16, seed=1):
    rng = np.random.default_rng(seed)
    centres = np.column_stack([_starts(k, 1, seed=seed)[:, 0], rng.normal(-1.5, 0.5, size=k)])
    return centres[:, None, :] + 1e-3 * rng.normal(size=(k, w, 3))


@pytest.mark.parametrize("noise", [(2, 0.0), None], ids=["noise-form", "plain-quadratic"])
def test_surrogate_moves_sample_the_exact_posterior(noise):
    """Exact whatever the surrogate: the noise form represents this target exactly, the plain
    quadratic cannot (s is not Gaussian); both must give the target's moments."""
    r = sample_ensembles(
        gaussian_and_scale, _starts3(), seed=5, max_steps=1500, chunk=100, min_ess=4000,
        names=["a", "b", "s"], moves="surrogate", noise=noise,
    )  # fmt: skip
    assert r.converged is True and r.burn >= 200  # the pilot and the first transitions
    x = r.chains.reshape(-1, 3)
    sigma = np.exp(x[:, 2])
    ess = np.array([r.diagnostics["parameters"][n]["ess_bulk"] for n in "abs"])
    truth = [MEAN[0], MEAN[1], TAU_S * math.sqrt(2.0 / math.pi)]
    sds = [1.0, 2.0, TAU_S * math.sqrt(1.0 - 2.0 / math.pi)]
    estimates = [x[:, 0].mean(), x[:, 1].mean(), sigma.mean()]
    for est, mu, sd, n in zip(estimates, truth, sds, ess, strict=True):
        assert abs(est - mu) < 4.0 * sd / math.sqrt(n)
    assert np.mean(sigma**2) == pytest.approx(TAU_S**2, rel=0.05)
    np.testing.assert_allclose(np.cov(x[:, :2].T), COV, rtol=0.1, atol=0.05)
    info = r.to_dict()
    assert info["move_set"] == "surrogate" and info["pilot"] == 100
    assert info["moves"] == [["SurrogateTransition", 0.8], ["DEMove", 0.16], ["StretchMove", 0.04]]
    assert all(s["fitted"] for s in info["surrogates"])
    if noise is not None:  # the exact form: transitions are (nearly) independent draws
        assert all(s["transition_acceptance"] > 0.95 for s in info["surrogates"])
        # exact up to the rounding of a 15-coefficient least-squares fit evaluated in the tails
        assert all(s["error_sd"] < 1e-4 for s in info["surrogates"])


def test_surrogate_moves_need_far_fewer_steps_per_effective_sample():
    settings = dict(seed=5, max_steps=600, chunk=600, min_ess=1e9, names=["a", "b", "s"])
    plain = sample_ensembles(gaussian_and_scale, _starts3(), **settings)
    fast = sample_ensembles(
        gaussian_and_scale, _starts3(), moves="surrogate", noise=(2, 0.0), **settings
    )
    per_step = {}  # bulk ESS per step after burn-in (the burn-in and thinning differ)
    for name, r in (("plain", plain), ("fast", fast)):
        ess = min(p["ess_bulk"] for p in r.diagnostics["parameters"].values())
        per_step[name] = ess / (r.n_steps - r.burn)
    assert per_step["fast"] > 5.0 * per_step["plain"]
    assert np.max(fast.tau) < np.max(plain.tau) / 3.0


def test_surrogate_run_resumes_bitwise_and_ignores_chunk_boundaries(tmp_path):
    starts = _starts3(k=2, w=8)
    settings = dict(seed=21, min_ess=1e9, moves="surrogate", pilot=30, noise=(2, 0.0))
    full = sample_ensembles(gaussian_and_scale, starts, max_steps=150, chunk=40, **settings)
    other_chunks = sample_ensembles(gaussian_and_scale, starts, max_steps=150, chunk=75, **settings)
    np.testing.assert_array_equal(other_chunks.chains[:, -50:], full.chains[:, -50:])
    path = tmp_path / "run.h5"
    first = sample_ensembles(
        gaussian_and_scale, starts, max_steps=70, chunk=40, backend=path, **settings
    )
    with h5py.File(path, "r") as f:
        assert f.attrs["moves"] == "surrogate"
        for k, info in enumerate(first.to_dict()["surrogates"]):
            # the backend records the kernel the ensemble samples with, and since when
            steps, outcomes = zip(*info["fits"], strict=True)
            uses = [o == "settled" or (i == 0 and o == "fitted") for i, o in enumerate(outcomes)]
            changes = [i for i in range(len(uses)) if uses[i] or (i > 0 and uses[i - 1])]
            attrs = f[f"ensemble_{k}"].attrs
            assert changes and attrs["surrogate_step"] == steps[changes[-1]]
            assert attrs["surrogate_fitted"] == int(info["fitted"]) == int(uses[changes[-1]])
    assert first.n_steps == 70
    resumed = sample_ensembles(
        gaussian_and_scale, starts, max_steps=150, chunk=40, backend=path, resume=True, **settings
    )
    np.testing.assert_array_equal(resumed.chains, full.chains)
    np.testing.assert_array_equal(resumed.lp, full.lp)
    with pytest.raises(BadInput, match="pilot = 30, this run has pilot = 40"):
        sample_ensembles(
            gaussian_and_scale, starts, max_steps=150, chunk=40, backend=path, resume=True,
            **{**settings, "pilot": 40},
        )  # fmt: skip
    with pytest.raises(BadInput, match="moves = surrogate, this run has moves = de-stretch"):
        sample_ensembles(
            gaussian_and_scale, starts, max_steps=150, chunk=40, backend=path, resume=True,
            seed=21, min_ess=1e9,
        )  # fmt: skip


def _assert_resume_repeats(full, starts, settings, tmp_path, *, stop: int, max_steps: int):
    """Stopped at ``stop`` and resumed to ``max_steps``: ``full``'s draws, fits and trials."""
    path = tmp_path / "run.h5"
    sample_ensembles(gaussian_and_scale, starts, max_steps=stop, backend=path, **settings)
    resumed = sample_ensembles(
        gaussian_and_scale, starts, max_steps=max_steps, backend=path, resume=True, **settings
    )
    np.testing.assert_array_equal(resumed.chains, full.chains)
    again, info = resumed.to_dict()["surrogates"], full.to_dict()["surrogates"]
    assert [(i["fits"], i["trials"]) for i in again] == [(i["fits"], i["trials"]) for i in info]


def test_fits_that_fail_their_trial_are_never_used_and_a_resume_repeats_the_trials(
    tmp_path, monkeypatch
):
    import bayesbrdf.inference.sampling as sampling

    monkeypatch.setattr(sampling, "MIN_TRIAL_ACCEPTANCE", 1.01)  # no trial can pass
    starts = _starts3(k=2, w=8)
    settings = dict(seed=21, min_ess=1e9, moves="surrogate", pilot=30, noise=(2, 0.0), chunk=40)
    full = sample_ensembles(gaussian_and_scale, starts, max_steps=150, **settings)
    for info in full.to_dict()["surrogates"]:
        outcomes = [o for _, o in info["fits"]]
        assert set(outcomes) <= {"failed", "fitted", "poor"} and "poor" in outcomes
        assert not info["fitted"] and "transition_acceptance" not in info  # plain steps only
        # a trial for each fit that would have been used, scored well (the fits are good)
        assert [t[0] for t in info["trials"]] == [s for s, o in info["fits"] if o == "poor"]
        assert all(0.5 < t[1] <= 1.0 for t in info["trials"])
    _assert_resume_repeats(full, starts, settings, tmp_path, stop=70, max_steps=150)


def test_a_settled_surrogate_that_fails_a_later_trial_is_dropped_and_refitted(
    tmp_path, monkeypatch
):
    import bayesbrdf.inference.sampling as sampling

    real = sampling._trial
    monkeypatch.setattr(  # the trial of ensemble 0 at step 120 fails
        sampling, "_trial", lambda *a: 0.0 if (a[2], a[6]) == (120, 0) else real(*a)
    )
    starts = _starts3(k=2, w=8)
    settings = dict(seed=21, min_ess=1e9, moves="surrogate", pilot=30, noise=(2, 0.0), chunk=40)
    full = sample_ensembles(gaussian_and_scale, starts, max_steps=300, **settings)
    info = full.to_dict()["surrogates"]
    fits = info[0]["fits"]
    assert fits[:4] == [[30, "fitted"], [60, "fitted"], [90, "settled"], [120, "dropped"]]
    assert fits[-1][1] == "settled" and info[0]["fitted"]  # fitted again, and settled
    assert [t[0] for t in info[1]["trials"]][-3:] == [240, 270, 300]  # tried at every pilot
    assert "dropped" not in [o for _, o in info[1]["fits"]]
    assert full.burn >= fits[-1][0]
    _assert_resume_repeats(full, starts, settings, tmp_path, stop=100, max_steps=300)


def test_without_enough_pilot_draws_the_run_goes_on_with_plain_moves():
    r = sample_ensembles(
        gaussian_and_scale, _starts3(k=2, w=6), seed=1, max_steps=60, chunk=60, min_ess=1e9,
        moves="surrogate", pilot=4,
    )  # fmt: skip
    assert r.n_steps == 60
    assert [s["fitted"] for s in r.to_dict()["surrogates"]] == [False, False]


SD_STEEP = 0.01


def steep(z: np.ndarray) -> np.ndarray:
    """An isotropic Gaussian (mean 0.5, sd 0.01) in 3 dimensions."""
    return -0.5 * np.sum(((z - 0.5) / SD_STEEP) ** 2, axis=1)


def _far_starts(k=2, w=8, offset=40.0, seed=3):
    """Walkers in a ball of 0.3 sd, ``offset`` sd from the mode: ~2400 nats below it."""
    rng = np.random.default_rng(seed)
    return 0.5 + offset * SD_STEEP + 0.3 * SD_STEEP * rng.normal(size=(k, w, 3))


def test_surrogates_are_refitted_until_the_walkers_have_climbed_to_the_bulk(tmp_path):
    """Pilots on the climb fail to fit or do not settle (synthetic:plastic's case); a later fit
    settles, burn-in ends after it, and the draws are the target's (the kernel stays exact)."""
    settings = dict(seed=3, chunk=100, min_ess=1e9, moves="surrogate", pilot=30)
    r = sample_ensembles(steep, _far_starts(), max_steps=800, **settings)
    info = r.to_dict()["surrogates"]
    last_fit = 0
    for s in info:
        outcomes = [o for _, o in s["fits"]]
        assert outcomes[0] == "failed"  # the first pilot is all climb
        assert outcomes[-1] == "settled" and "settled" not in outcomes[:-1]
        assert len(outcomes) < 10  # settled long before MAX_FITS
        assert [step for step, _ in s["fits"]] == list(range(30, 30 * len(outcomes) + 1, 30))
        assert s["transition_acceptance"] > 0.9  # fitted in the bulk: near-independent draws
        last_fit = max(last_fit, s["fits"][-1][0])
    assert last_fit > 60 and r.burn >= last_fit  # more than the two fits of a walk-in start
    x = r.chains.reshape(-1, 3)
    ess = min(p["ess_bulk"] for p in r.diagnostics["parameters"].values())
    np.testing.assert_allclose(x.mean(axis=0), 0.5, atol=5 * SD_STEEP / math.sqrt(ess))
    np.testing.assert_allclose(x.std(axis=0), SD_STEEP, rtol=0.15)
    # Stopped in the middle of the refits and resumed: the same transitions.
    path = tmp_path / "run.h5"
    sample_ensembles(steep, _far_starts(), max_steps=50, backend=path, **settings)
    resumed = sample_ensembles(
        steep, _far_starts(), max_steps=800, backend=path, resume=True, **settings
    )
    np.testing.assert_array_equal(resumed.chains, r.chains)


def truncated(z: np.ndarray) -> np.ndarray:
    """N(0.98, 0.02) cut at 1 (a Fresnel F0 against its bound) times N(0, 1)."""
    lp = -0.5 * ((z[:, 0] - 0.98) / 0.02) ** 2 - 0.5 * z[:, 1] ** 2
    return np.where(z[:, 0] <= 1.0, lp, -np.inf)


def test_surrogate_boxes_cut_to_the_support_keep_proposals_inside_it():
    from scipy import stats

    rng = np.random.default_rng(0)
    starts = np.column_stack([0.97 + 0.002 * rng.normal(size=64), 0.1 * rng.normal(size=64)])
    settings = dict(seed=1, max_steps=1000, chunk=100, min_ess=1e9, moves="surrogate")
    bounds = np.array([[-np.inf, 1.0], [-np.inf, np.inf]])
    runs = {
        cut: sample_ensembles(truncated, starts.reshape(4, 16, 2), bounds=b, **settings)
        for cut, b in ((False, None), (True, bounds))
    }
    accept = {
        cut: [s["transition_acceptance"] for s in r.to_dict()["surrogates"]]
        for cut, r in runs.items()
    }
    # without the cut, the quadratic proposes F0 > 1 (16 % of the time here): rejected
    assert min(accept[True]) > 0.95 and max(accept[False]) < 0.92
    truth = stats.truncnorm(-np.inf, 1.0, loc=0.98, scale=0.02)
    for r in runs.values():  # exact either way
        x = r.chains.reshape(-1, 2)[:, 0]
        ess = r.diagnostics["parameters"]["p0"]["ess_bulk"]
        assert abs(x.mean() - truth.mean()) < 5 * truth.std() / math.sqrt(ess)
        assert x.std() == pytest.approx(truth.std(), rel=0.1)


def test_bad_move_settings():
    with pytest.raises(BadInput, match="unknown move set 'hmc'"):
        sample_ensembles(gaussian_and_scale, _starts3(), seed=0, max_steps=10, moves="hmc")
    with pytest.raises(BadInput, match="pilot must be >= 4 and below max_steps = 100, got 100"):
        sample_ensembles(
            gaussian_and_scale, _starts3(), seed=0, max_steps=100, moves="surrogate", pilot=100
        )


TRAP = np.array([12.0, 0.0])


def _mode_and_a_trap(z: np.ndarray, trap: np.ndarray, log_mass: float) -> np.ndarray:
    """N(0, I) and a narrow mode (sd 0.05) at ``trap`` holding e^``log_mass`` of the mass."""
    major = -0.5 * np.sum(z**2, axis=1) - np.log(2 * np.pi)
    d = z - trap
    minor = log_mass - 0.5 * np.sum(d**2, axis=1) / 0.05**2 - np.log(2 * np.pi * 0.05**2)
    return np.logaddexp(major, minor)


def one_mode_and_a_trap(z: np.ndarray) -> np.ndarray:
    """N(0, I) and, 12 sd away, a narrow mode (sd 0.05) holding e^-40 of the mass."""
    return _mode_and_a_trap(z, TRAP, -40.0)


def _redraw_near(z, n, rng, w=8):
    """The test's start distribution at ``z``: a centre within 1 sd, walkers in a ball."""
    centres = z + rng.standard_normal((n, 1, 2))
    return centres + 1e-3 * rng.standard_normal((n, w, 2))


def _trap_starts(w=8, seed=3):
    rng = np.random.default_rng(seed)
    centres = np.vstack([rng.standard_normal((3, 2)), TRAP[None]])
    return centres[:, None, :] + 1e-3 * rng.standard_normal((4, w, 2))


TRAP_SETTINGS = dict(
    seed=4, min_ess=2000, moves="surrogate", pilot=30, chunk=60, redraw=_redraw_near
)  # fmt: skip


def test_an_ensemble_stuck_in_a_trap_is_restarted_and_the_run_samples_the_mode(tmp_path):
    """Ensemble 3 starts in a narrow mode with e^-40 of the mass, 25 nats below the barrier to
    the main mode: without restarts it stays there and the run cannot converge."""
    settings = TRAP_SETTINGS
    starts = _trap_starts()
    r = sample_ensembles(one_mode_and_a_trap, starts, max_steps=3000, **settings)
    fits = r.to_dict()["surrogates"]
    restarts = [[s for s, o in f["fits"] if o == "restarted"] for f in fits]
    assert restarts[:3] == [[], [], []] and len(restarts[3]) == 1
    assert r.converged and r.burn >= restarts[3][0]
    x = r.chains.reshape(-1, 2)
    assert np.all(x[:, 0] < 6.0)  # no draw left in the trap
    se = 1.0 / np.sqrt(r.diagnostics["min_ess_bulk"])
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=5 * se)
    np.testing.assert_allclose(x.std(axis=0), 1.0, atol=0.1)
    # without restarts the trapped ensemble never leaves
    plain = {**settings, "redraw": None}
    kept = sample_ensembles(one_mode_and_a_trap, starts, max_steps=300, **plain)
    assert not kept.converged
    assert np.all(kept.chains[kept.ensemble == 3][..., 0] > 11.0)
    # a run stopped at the restart, or after it, and resumed makes the same draws
    short = sample_ensembles(one_mode_and_a_trap, starts, max_steps=restarts[3][0] + 300,
                             **settings)  # fmt: skip
    for i, stop in enumerate((restarts[3][0], restarts[3][0] + 45)):
        path = tmp_path / f"run{i}.h5"
        sample_ensembles(one_mode_and_a_trap, starts, max_steps=stop, backend=path, **settings)
        resumed = sample_ensembles(
            one_mode_and_a_trap, starts, max_steps=restarts[3][0] + 300, backend=path,
            resume=True, **settings,
        )  # fmt: skip
        np.testing.assert_array_equal(resumed.chains, short.chains)
        again, info = resumed.to_dict()["surrogates"], short.to_dict()["surrogates"]
        assert [(i["fits"], i["trials"]) for i in again] == [(i["fits"], i["trials"]) for i in info]


def test_a_trapped_ensemble_is_restarted_when_no_surrogate_passes_its_trial(monkeypatch):
    """Restarts do not wait for a surrogate: with every fit failing its trial (plain steps
    throughout), the ensemble in the trap is still restarted and the run samples the mode."""
    import bayesbrdf.inference.sampling as sampling

    monkeypatch.setattr(sampling, "MIN_TRIAL_ACCEPTANCE", 2.0)  # no trial can pass
    settings = TRAP_SETTINGS
    r = sample_ensembles(one_mode_and_a_trap, _trap_starts(), max_steps=3000, **settings)
    fits = r.to_dict()["surrogates"]
    assert all(o in ("poor", "failed", "fitted", "restarted") for f in fits for _, o in f["fits"])
    restarts = [[s for s, o in f["fits"] if o == "restarted"] for f in fits]
    assert restarts[:3] == [[], [], []] and len(restarts[3]) == 1
    assert r.converged and r.burn >= restarts[3][0]
    x = r.chains.reshape(-1, 2)
    assert np.all(x[:, 0] < 6.0)
    se = 1.0 / np.sqrt(r.diagnostics["min_ess_bulk"])
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=5 * se)
    np.testing.assert_allclose(x.std(axis=0), 1.0, atol=0.1)


FAR_TRAP = np.array([30.0, 0.0])


def one_mode_and_a_far_trap(z: np.ndarray) -> np.ndarray:
    """N(0, I) and, 30 sd away, a narrow mode (sd 0.05) whose peak is 23 nats below N's."""
    return _mode_and_a_trap(z, FAR_TRAP, -29.0)


def test_stray_walkers_are_moved_onto_their_ensemble_s_draws(tmp_path, monkeypatch):
    """Walker 5 of ensemble 1 and walker 0 of ensemble 2 start in a far trap, the other 30
    walkers in the main mode. Ensemble moves cannot bring a lone walker back: a stretch move
    lands on the line through another walker, at least half way from it (−114 there, against
    the trap's −25), and a DE step is as long as the bulk's differences. So the run cannot
    converge. Reset at the first pilot, they sample the mode.
    """
    import bayesbrdf.inference.sampling as sampling

    target = one_mode_and_a_far_trap
    settings = TRAP_SETTINGS
    starts = _trap_starts()
    starts[3] = starts[0] + 0.3  # every ensemble in the main mode
    starts[1, 5] = starts[2, 0] = FAR_TRAP
    r = sample_ensembles(target, starts, max_steps=3000, **settings)
    info = r.to_dict()["surrogates"]
    assert [i["walker_resets"] for i in info] == [[], [[30, [5]]], [[30, [0]]], []]
    assert all(o != "restarted" for i in info for _, o in i["fits"])
    assert r.converged and r.burn >= 30
    x = r.chains.reshape(-1, 2)
    assert np.all(x[:, 0] < 6.0)
    se = 1.0 / np.sqrt(r.diagnostics["min_ess_bulk"])
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=5 * se)
    np.testing.assert_allclose(x.std(axis=0), 1.0, atol=0.1)
    # without restarts, and with plain steps throughout (every trial failing, as on
    # specular-red-phenolic), the two walkers never leave
    with monkeypatch.context() as m:
        m.setattr(sampling, "MIN_TRIAL_ACCEPTANCE", 2.0)
        kept = sample_ensembles(target, starts, max_steps=300, **{**settings, "redraw": None})
    assert not kept.converged
    assert np.all(kept.chains[[8 + 5, 16], :, 0] > 29.0)
    # a run stopped after the reset and resumed makes the same draws
    path = tmp_path / "run.h5"
    sample_ensembles(target, starts, max_steps=45, backend=path, **settings)
    resumed = sample_ensembles(
        target, starts, max_steps=r.n_steps, backend=path, resume=True, **settings
    )
    np.testing.assert_array_equal(resumed.chains, r.chains)
    assert [i["walker_resets"] for i in resumed.to_dict()["surrogates"]] == [
        i["walker_resets"] for i in info
    ]


def test_strays_are_walkers_that_stay_below_the_bulk_for_the_whole_window():
    from bayesbrdf.inference.restarts import bulk_draws, stray_gap, strays

    rng = np.random.default_rng(2)
    for n_dim in (2, 12):
        lp = -0.5 * rng.chisquare(n_dim, size=(75, 32))  # a Gaussian bulk, one walker apart
        lp[:, 5] -= stray_gap(n_dim) + 2.0 + 0.5 * np.median(rng.chisquare(n_dim, 1000))
        assert strays(lp, n_dim).tolist() == [5]
        # a walker below the bulk for most of the window but not all of it is no stray
        lp[:, 5] = np.where(np.arange(75) == 40, -0.5 * n_dim, lp[:, 5])
        assert strays(lp, n_dim).size == 0
    bulk = -0.5 * rng.chisquare(12, size=(75, 32))
    assert strays(bulk, 12).size == 0
    # a stray is moved onto a bulk draw: another walker's, above the window's median
    bulk[:, 3] -= 40.0
    steps, walkers = bulk_draws(bulk, strays(bulk, 12))
    assert 3 not in walkers and steps.size > 0
    assert np.all(bulk[steps, walkers] >= np.median(bulk))
    assert strays(np.full((75, 32), -np.inf), 12).size == 0


def test_stationary_needs_the_draws_to_stay_in_the_earlier_window_s_box():
    from bayesbrdf.inference.restarts import stationary

    rng = np.random.default_rng(0)
    earlier = rng.standard_normal((2400, 3))
    assert stationary(earlier, rng.standard_normal((2400, 3)))
    # walkers climbing away: beyond the range widened by the range on each side
    span = earlier.max(axis=0) - earlier.min(axis=0)
    moved = rng.standard_normal((2400, 3)) + 2.5 * span
    assert not stationary(earlier, moved)
    # the share rule: 85 % inside is not enough, 95 % is
    for share, expected in ((0.85, False), (0.95, True)):
        mixed = rng.standard_normal((2000, 3))
        mixed[int(share * 2000) :] += 10 * span
        assert stationary(earlier, mixed) is expected
    assert not stationary(np.full((10, 3), np.nan), earlier)


def test_warm_surrogates_are_tried_on_the_starts_and_a_good_one_is_used_from_step_0(tmp_path):
    """A refit's warm kernels (a fold of K-fold CV): the earlier run's surrogate is used from
    the first step; one moved far from the posterior fails its trial and the ensemble fits its
    own after the pilot; the draws are the target's either way."""
    from dataclasses import replace

    settings = dict(seed=8, moves="surrogate", pilot=30, noise=(2, 0.0))
    first = sample_ensembles(
        gaussian_and_scale, _starts3(k=2, w=8), max_steps=150, chunk=50, min_ess=1e9, **settings
    )
    assert len(first.surrogates) == 2 and all(s is not None for s in first.surrogates)
    good, sur = first.surrogates
    shift = 50.0 * np.array([1.0, 1.0, 0.0])
    bad = replace(sur, mean=sur.mean + shift, low=sur.low + shift, high=sur.high + shift)
    walkers = first.chains[:, -1].reshape(2, 8, 3)
    warm = sample_ensembles(
        gaussian_and_scale, walkers, max_steps=3000, chunk=100, min_ess=2000,
        surrogates=(good, bad), **settings,
    )  # fmt: skip
    info = warm.to_dict()["surrogates"]
    assert info[0]["fits"][0] == [0, "settled"] and info[0]["trials"][0][0] == 0
    assert info[0]["trials"][0][1] > 0.3 and info[0]["transition_acceptance"] > 0.3
    assert info[1]["trials"][0][0] == 0 and info[1]["trials"][0][1] < 0.05
    assert info[1]["fits"][0][0] == 30  # not used: it fitted its own after the pilot
    assert warm.converged
    x = warm.chains.reshape(-1, 3)
    se = np.sqrt(np.diag(COV) / warm.diagnostics["min_ess_bulk"])
    np.testing.assert_array_less(np.abs(x[:, :2].mean(axis=0) - MEAN), 5 * se)
    np.testing.assert_allclose(x[:, :2].std(axis=0), np.sqrt(np.diag(COV)), rtol=0.1)
    np.testing.assert_allclose(np.exp(x[:, 2]).mean(), TAU_S * np.sqrt(2 / np.pi), rtol=0.1)
    # refused: with a backend (a resume could not rebuild them), the wrong count, other moves
    for bad_settings in (
        dict(settings, backend=tmp_path / "b.h5"),
        dict(settings, surrogates=(good,)),
        dict(settings, moves="de-stretch"),
    ):
        kwargs = {"surrogates": (good, None), **bad_settings}
        with pytest.raises(BadInput):
            sample_ensembles(gaussian_and_scale, walkers, max_steps=100, **kwargs)
