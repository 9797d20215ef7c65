"""fitting.fit_table: held-out cells, warm starts and their scoring (for cross-validation)."""

from dataclasses import replace

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.evaluation.plan import ReducedScene, compile_plan
from bayesbrdf.fitting import FitOptions, fit_table, with_quick
from bayesbrdf.io.sources import open_source
from bayesbrdf.physics.model import ModelSpec

CHEAP = dict(
    walkers=20, ensembles=2, chunk=20, max_steps=40, det_prior_weight=0.0, seed=3,
    n_candidates=50, n_map_starts=1,
)  # fmt: skip
SPEC = ModelSpec.parse("lambert+ggx")


@pytest.fixture(scope="module")
def table():
    return open_source("synthetic:metal-no-diffraction")


@pytest.fixture(scope="module")
def full(table):
    return fit_table(table, SPEC, replace(with_quick(FitOptions()), **CHEAP))


def _block(full) -> np.ndarray:
    """A contiguous block of cells that holds observations: θh bins 0-9, θd bins 20-39."""
    cells = np.zeros((90, 90), dtype=bool)
    cells[0:10, 20:40] = True
    assert cells[full.obs_cells()[:, 0], full.obs_cells()[:, 1]].sum() > 30
    return cells


def test_held_out_cells_leave_the_likelihood_and_are_scored_afterwards(table, full, monkeypatch):
    from bayesbrdf.inference import sampling, start

    heldout = _block(full)
    seen = {}
    real = sampling.sample_ensembles

    def spy(post, starts, **kwargs):
        seen["starts"] = np.array(starts)
        return real(post, starts, **kwargs)

    def no_laplace(*args, **kwargs):
        raise AssertionError("a warm start must not draw Laplace starts")

    monkeypatch.setattr(sampling, "sample_ensembles", spy)
    monkeypatch.setattr(start, "ensemble_starts", no_laplace)
    fold = fit_table(
        table, SPEC, replace(with_quick(FitOptions()), **CHEAP), heldout=heldout, warm=full
    )
    # the ensembles started from the full fit's last walkers
    np.testing.assert_array_equal(seen["starts"], full.final_walkers)
    cells = full.obs_cells()
    n_out = int(heldout[cells[:, 0], cells[:, 1]].sum())
    assert fold.run["log_likelihood"]["y"].shape[-1] == cells.shape[0] - n_out
    np.testing.assert_array_equal(fold.obs_cells(), cells)

    ll = fold.pointwise_log_likelihood(heldout)
    n_draws = fold.run["log_likelihood"]["y"].shape[1]
    assert ll.shape == (1, n_draws, n_out) and np.all(np.isfinite(ll))
    # Oracle: the Gaussian density of each held-out observation, from the plan's ρ at the same
    # (thinned) posterior draws, written out here.
    from bayesbrdf.inference.results import MAX_LOO_DRAWS, thinned_indices

    post = fold.run["posterior"]
    names = (*SPEC.parameter_names, "sigma0")
    x = np.stack([post[n].values.reshape(-1) for n in names], axis=1)
    x = x[thinned_indices(x.shape[0], MAX_LOO_DRAWS)]
    scene = ReducedScene(fold.reduced)
    rho = compile_plan(SPEC, scene, eps=fold.reduced.eps).evaluate(x[:, :-1])
    ih, id_ = scene.cells[:, 0], scene.cells[:, 1]
    mask = fold.reduced.valid[ih, id_] & scene.channel_mask
    p, c = np.nonzero(mask)
    pick = heldout[ih[p], id_[p]]
    p, c = p[pick], c[pick]
    y = fold.reduced.y[ih[p], id_[p], c]
    s2 = x[:, -1:] ** 2 + fold.reduced.sigma_y[ih[p], id_[p], c] ** 2
    r = y - np.log(rho[:, p, c] + fold.reduced.eps)
    expected = -0.5 * (r**2 / s2 + np.log(2 * np.pi * s2))
    np.testing.assert_allclose(ll[0], expected, rtol=1e-9, atol=1e-9)
    # the kept cells' likelihood does not see the held-out data: scoring them is not free
    assert ll.mean() < fold.pointwise_log_likelihood(~heldout).mean() + 5.0


def test_bad_held_out_masks_and_warm_starts_are_refused(table, full):
    opts = replace(with_quick(FitOptions()), **CHEAP)
    with pytest.raises(BadInput, match=r"heldout must be a \(90, 90\) boolean mask"):
        fit_table(table, SPEC, opts, heldout=np.zeros((90, 89), dtype=bool))
    with pytest.raises(BadInput, match="warm start is a fit of lambert\\+ggx"):
        fit_table(table, ModelSpec.parse("lambert+beckmann"), opts, warm=full)
    with pytest.raises(BadInput, match="walkers of shape"):
        fit_table(table, SPEC, replace(opts, walkers=22), warm=full)


@pytest.mark.parametrize("preset", ["metal-diffraction", "plastic"])
def test_the_guided_map_start_lies_near_a_synthetic_truth(preset):
    """The derivative test's specular fit, mapped to the model's parameters (_guided_start)."""
    from bayesbrdf.dettest import compute_dettest
    from bayesbrdf.fitting import _guided_start
    from bayesbrdf.io.synthetic import PRESETS
    from bayesbrdf.reduction import reduce_table

    truth = PRESETS[preset].parameters
    reference = compute_dettest(reduce_table(open_source(f"synthetic:{preset}"))).reference
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    names = (*truth, "sigma0")
    draws = np.full((5, len(names)), 0.5)
    start = _guided_start(reference, spec, names, draws)
    for name, rel in (("alpha", 0.1), ("ks", 0.1), ("psd_A", 0.25), ("psd_b", 0.15)):
        assert start[name] == pytest.approx(truth[name], rel=rel), name
    for c in "RGB":
        assert start[f"kd_{c}"] == pytest.approx(truth[f"kd_{c}"], abs=0.02)
    # other Fresnel forms keep the prior draws' medians; no GGX or Beckmann lobe: no start
    conductor = ModelSpec.parse("lambert+ggx+diffraction", fresnel="conductor")
    start = _guided_start(reference, conductor, ("alpha", "n_R", "k_R"), np.full((5, 3), 0.5))
    assert start["n_R"] == start["k_R"] == 0.5 and start["alpha"] == reference.alpha
    tabulated = ModelSpec.parse("lambert+tabulated+diffraction")
    assert _guided_start(reference, tabulated, names, draws) is None


def test_a_fit_passes_a_restart_draw_at_the_mode_nearest_the_point_it_is_given(
    table, full, monkeypatch
):
    """``redraw`` (bayesbrdf.inference.restarts) polishes its point into a mode and draws
    ensembles there as the starts were drawn: finite, inside the support, spread around it."""
    from bayesbrdf.inference import sampling

    seen, real = {}, sampling.sample_ensembles

    def capture(post, starts, **kwargs):
        seen.update(post=post, starts=starts, **kwargs)
        return real(post, starts, **kwargs)

    monkeypatch.setattr(sampling, "sample_ensembles", capture)
    fit_table(table, SPEC, replace(with_quick(FitOptions()), **CHEAP))
    post, bounds, mode = seen["post"], seen["bounds"], seen["start_record"]["map_z"]
    away = mode + 0.05 * (bounds[:, 1] - mode).clip(max=1.0)  # off the mode, inside the box
    drawn = seen["redraw"](away, 3, np.random.default_rng(0))
    assert drawn.shape == (3, *seen["starts"].shape[1:])
    flat = drawn.reshape(-1, drawn.shape[-1])
    assert np.all(np.isfinite(post(flat)))
    assert np.all((flat > bounds[:, 0]) & (flat < bounds[:, 1]))
    centres = drawn.mean(axis=1)
    assert len({tuple(c) for c in np.round(centres, 12)}) == 3  # three independent centres
    # drawn around the mode the point is polished into (here the MAP), not around the point:
    # the same generator from the MAP itself gives the same ensembles
    again = seen["redraw"](mode, 3, np.random.default_rng(0))
    sd = flat.std(axis=0)
    assert np.all(np.abs(again - drawn).max(axis=(0, 1)) < 0.1 * sd)
    assert np.any(np.abs(away - mode) > 10 * sd)  # which the point is not


def test_a_refit_takes_its_warm_start_s_surrogates_only_with_surrogate_moves_and_no_backend():
    from types import SimpleNamespace

    from bayesbrdf.fitting import _warm_surrogates

    warm = SimpleNamespace(final_surrogates=(None, "s1"))
    surrogate = FitOptions(moves="surrogate")
    assert _warm_surrogates(warm, surrogate) == (None, "s1")
    assert _warm_surrogates(None, surrogate) is None
    assert _warm_surrogates(warm, FitOptions(moves="de-stretch")) is None
    assert _warm_surrogates(warm, replace(surrogate, backend="b.h5")) is None
    assert _warm_surrogates(SimpleNamespace(final_surrogates=(None, None)), surrogate) is None
    assert _warm_surrogates(SimpleNamespace(final_surrogates=()), surrogate) is None
