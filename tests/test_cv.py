"""Blocked K-fold cross-validation (bayesbrdf.cv): blocks, block-sum standard errors, folds.

The K-fold driver is checked end to end through ``arviz_stats.loo_kfold`` with a stand-in for
the refit (``fit_table`` replaced by a model whose held-out log-likelihood is known), so that
the fold plumbing — whole blocks per fold, held-out masks, observation order, pointwise ELPD —
is compared with a direct computation in milliseconds.
"""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

import bayesbrdf.cv as cv
from bayesbrdf.core.errors import BadInput
from bayesbrdf.fitting import FitOptions

# ---- blocks -------------------------------------------------------------------------------------


def test_block_labels_are_contiguous_rectangles_of_the_stated_shape():
    lab = cv.block_labels()
    rows, cols = cv.BLOCK_SHAPE
    assert lab.shape == (90, 90)
    assert np.unique(lab).size == (90 // rows) * (90 // cols) == 36
    for b in np.unique(lab):
        ii, jj = np.nonzero(lab == b)
        # a full rectangle: its bounding box holds exactly its cells
        assert ii.max() - ii.min() + 1 == rows and jj.max() - jj.min() + 1 == cols
        assert ii.size == rows * cols
    # neighbours in the same block share a label; a step across a block edge changes it
    assert lab[rows - 1, 0] == lab[0, 0] != lab[rows, 0]
    assert lab[0, cols - 1] == lab[0, 0] != lab[0, cols]


def test_block_labels_with_a_remainder_and_bad_shapes():
    lab = cv.block_labels((40, 90))  # rows 0-39, 40-79, 80-89
    assert np.unique(lab).tolist() == [0, 1, 2]
    assert (lab == 2).sum() == 10 * 90
    for bad in ((0, 15), (15, 91)):
        with pytest.raises(BadInput, match="block shape"):
            cv.block_labels(bad)


def test_obs_blocks_and_n_blocks():
    cells = np.array([[0, 0], [0, 0], [14, 14], [15, 0], [89, 89]])
    g = cv.obs_blocks(cells)
    assert g.tolist() == [0, 0, 0, 6, 35]
    mask = np.zeros((90, 90), dtype=bool)
    mask[cells[:, 0], cells[:, 1]] = True
    assert cv.n_blocks(mask) == 3


def test_check_k():
    cv.check_k(2)
    cv.check_k(36)
    for bad, match in ((1, "at least 2"), (0, "at least 2"), (37, "36 blocks"), (2.5, "at least")):
        with pytest.raises(BadInput, match=match):
            cv.check_k(bad)
    with pytest.raises(BadInput, match="more folds than the 5 blocks"):
        cv.check_k(6, 5)


# ---- block-sum standard errors ------------------------------------------------------------------


def test_block_paired_difference_against_a_hand_computation():
    rng = np.random.default_rng(3)
    groups = np.repeat([4, 9, 2, 7, 1], [30, 10, 25, 5, 40])
    a, b = rng.normal(size=110), rng.normal(size=110)
    delta, dse = cv.block_paired_difference(a, b, groups)
    sums = [float(np.sum((a - b)[groups == g])) for g in (1, 2, 4, 7, 9)]
    mean = sum(sums) / 5
    var = sum((s - mean) ** 2 for s in sums) / 4  # ddof 1
    assert delta == pytest.approx(float(np.sum(a - b)))
    assert dse == pytest.approx(math.sqrt(5 * var))
    assert cv.block_se(a - b, groups) == pytest.approx(dse)


def test_block_se_does_not_shrink_with_correlated_residuals():
    """A shared offset per block: the pointwise dse sees none of it, the block dse all of it."""
    rng = np.random.default_rng(4)
    n_blocks, per = 36, 500
    groups = np.repeat(np.arange(n_blocks), per)
    offset = np.repeat(rng.normal(0.0, 0.2, n_blocks), per)  # correlated within a block
    d = offset + rng.normal(0.0, 0.01, n_blocks * per)
    pointwise = math.sqrt(d.size) * d.std()
    _, block = cv.block_paired_difference(d, np.zeros_like(d), groups)
    # true sd of the sum: sqrt(36) * 0.2 * 500 = 600; the iid one is ~sqrt(18000) * 0.2 = 27
    assert 400 < block < 800
    assert block > 10 * pointwise


def test_block_paired_difference_refuses_unpaired_or_nan():
    with pytest.raises(ValueError):
        cv.block_paired_difference(np.zeros(3), np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError):
        cv.block_paired_difference(np.array([0.0, np.nan]), np.zeros(2), np.zeros(2))
    assert cv.block_se(np.ones(5), np.zeros(5)) == 0.0  # one block: no spread to estimate


# ---- the K-fold driver through arviz_stats.loo_kfold --------------------------------------------


def _fake_full(n_draws=40, seed=0):
    """A full fit over cells of two θh bands x all θd < 60, with known per-draw log-likelihoods."""
    import xarray as xr

    rng = np.random.default_rng(seed)
    cells = np.array([(i, j) for i in range(0, 30) for j in range(0, 60)])
    obs = np.repeat(cells, 3, axis=0)  # three channels per cell, C order
    n = obs.shape[0]
    ll = rng.normal(-1.0, 0.3, (1, n_draws, n))
    run = xr.DataTree.from_dict(
        {
            "/": xr.Dataset(
                attrs={"sampling": json.dumps({"n_steps": 400}), "json_attrs": '["sampling"]'}
            ),
            "posterior": xr.Dataset({"a": (("chain", "draw"), np.zeros((1, n_draws)))}),
            "log_likelihood": xr.Dataset({"y": (("chain", "draw", "obs"), ll)}),
        }
    )
    fake = SimpleNamespace(run=run, spec="spec", obs_cells=lambda: obs.copy(), final_surrogates=())
    return fake, ll


def test_kfold_folds_are_whole_blocks_and_elpd_is_the_direct_one(monkeypatch):
    full, ll = _fake_full()
    obs = full.obs_cells()
    # held-out log-likelihood of the fold refits: the full one shifted by -0.5 (known truth)
    calls = []

    def fake_fit_table(table, spec, options, *, heldout, warm, progress=None):
        calls.append((heldout.copy(), options))
        pick = heldout[obs[:, 0], obs[:, 1]]

        def pointwise(cells):
            assert np.array_equal(cells, heldout)
            return ll[..., pick] - 0.5

        tree = full.run.copy()
        tree.attrs = {
            "sampling": json.dumps({"diagnostics": {"max_nested_rhat": 1.001}}),
            "json_attrs": '["sampling"]',
        }
        return SimpleNamespace(run=tree, pointwise_log_likelihood=pointwise)

    monkeypatch.setattr(cv, "fit_table", fake_fit_table)
    res = cv.kfold("table", full, FitOptions(max_steps=1000, chunk=50), k=4, seed=7)

    groups = cv.obs_blocks(obs)
    assert np.array_equal(res.groups, groups)
    assert len(calls) == 4 and res.k == 4
    # each fold's held-out cells are whole blocks, the folds partition the observed cells
    seen = np.zeros((90, 90), dtype=int)
    labels = cv.block_labels()
    for heldout, options in calls:
        blocks = np.unique(labels[heldout])
        assert np.array_equal(heldout, np.isin(labels, blocks) & (seen == 0) & _observed(obs))
        seen += heldout
        chunk = max(50, math.ceil(cv.FOLD_STEPS * 400))  # a share of the full fit's 400 steps
        assert (options.max_steps, options.chunk, options.backend) == (400, chunk, None)
        assert options.max_nested_rhat == cv.FOLD_MAX_RHAT
    assert np.array_equal(seen > 0, _observed(obs)) and seen.max() == 1
    # folds per observation: whole blocks, 1..K
    for g in np.unique(groups):
        assert np.unique(res.folds[groups == g]).size == 1
    assert set(np.unique(res.folds)) == {1, 2, 3, 4}
    # pointwise ELPD: log mean exp over draws of the held-out log-likelihood
    direct = np.log(np.mean(np.exp(ll[0] - 0.5), axis=0))
    np.testing.assert_allclose(res.elpd_i, direct, rtol=1e-10)
    assert res.elpd == pytest.approx(direct.sum())
    assert res.se == pytest.approx(cv.block_se(direct, groups))
    assert res.reliable and res.fold_max_nested_rhat == [1.001] * 4
    js = res.to_json()
    assert js["n_blocks"] == 8 and js["k"] == 4 and len(js["fold_wall_s"]) == 4


def _observed(obs):
    m = np.zeros((90, 90), dtype=bool)
    m[obs[:, 0], obs[:, 1]] = True
    return m


def test_kfold_refuses_more_folds_than_blocks_before_any_refit(monkeypatch):
    full, _ = _fake_full()
    monkeypatch.setattr(cv, "fit_table", lambda *a, **k: pytest.fail("refit before the check"))
    with pytest.raises(BadInput, match="more folds than the 8 blocks"):
        cv.kfold("table", full, FitOptions(), k=9)


def test_fold_options():
    full, _ = _fake_full()
    # chunks of a tenth of the full fit's 400 steps (at least its own chunk), up to 400 steps
    o = cv.fold_options(FitOptions(max_steps=6000, chunk=100, backend="x.h5"), full)
    assert (o.max_steps, o.chunk, o.backend, o.resume) == (400, 100, None, False)
    o = cv.fold_options(FitOptions(max_steps=6000, chunk=10), full)
    assert (o.max_steps, o.chunk) == (400, math.ceil(cv.FOLD_STEPS * 400))
    o = cv.fold_options(FitOptions(max_steps=6000, chunk=10), full, fold_steps=0.5)
    assert (o.max_steps, o.chunk) == (400, 200)
    # judged by nested R-hat alone; plain moves unless the full fit ended with surrogates
    o = cv.fold_options(FitOptions(moves="surrogate"), full)
    assert (o.max_nested_rhat, o.min_ess, o.moves) == (cv.FOLD_MAX_RHAT, 1.0, "de-stretch")
    full.final_surrogates = (None, "a surrogate")
    o = cv.fold_options(FitOptions(chunk=100), full)  # warm kernels mix in a few steps
    assert (o.moves, o.chunk, o.max_steps) == ("surrogate", math.ceil(cv.FOLD_STEPS * 400), 400)
    o = cv.fold_options(FitOptions(chunk=100), full, fold_steps=0.01)
    assert o.chunk == cv.WARM_MIN_CHUNK
    assert cv.fold_options(FitOptions(max_steps=100, chunk=100), full).moves == "de-stretch"
    full.final_surrogates = (None, None)
    assert cv.fold_options(FitOptions(), full).moves == "de-stretch"
    o = cv.fold_options(FitOptions(max_steps=60, chunk=60), full)
    assert (o.max_steps, o.chunk) == (60, 60)  # never more than the full fit's cap
    with pytest.raises(BadInput, match="fold_steps"):
        cv.fold_options(FitOptions(), full, fold_steps=0.0)
