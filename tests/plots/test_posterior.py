"""Posterior plots through arviz-plots: one line per ensemble, units, truths, targets."""

from types import SimpleNamespace

import numpy as np
import pytest
from arviz_plots import PlotCollection, PlotMatrix
from matplotlib.colors import to_rgba

from bayesbrdf.plots import (
    by_ensemble,
    parameter_label,
    plot_ess,
    plot_forest,
    plot_marginals,
    plot_pair,
    plot_rank,
    plot_rhat,
    plot_trace,
)
from bayesbrdf.plots.posterior import TRUTH_COLOUR, scalar_names

NAMES = ("alpha", "psd_b", "F0_R", "sigma0")
TRUTH = {"alpha": 0.08, "psd_b": 2.0, "F0_R": 0.9}


def axes_of(pc, visual="plot"):
    """The axes of a PlotCollection, by variable name."""
    plots = pc.viz[visual] if visual in pc.viz else pc.viz.children[visual]
    return {n: plots[n].item() for n in plots.data_vars}


def figure(pc):
    return pc.viz["figure"].item()


def test_by_ensemble_stacks_walkers_step_major(make_run):
    run = make_run(n_ens=3, walkers=4, draws=7)
    tree = by_ensemble(run)
    post = tree["posterior"]
    assert dict(post.sizes) == {"chain": 3, "draw": 28}
    assert list(post["chain"].values) == [0, 1, 2]
    assert post.attrs["walkers_per_ensemble"] == 4 and post.attrs["steps"] == 7
    original = run["posterior"]["psd_b"].values  # (walker, step); ensemble e = walkers 4e..4e+3
    for e, w, t in [(0, 0, 0), (1, 2, 5), (2, 3, 6)]:
        assert post["psd_b"].values[e, t * 4 + w] == original[4 * e + w, t]
    assert tree.attrs["source"] == "synthetic:test"
    assert list(by_ensemble(run, ["alpha"])["posterior"].data_vars) == ["alpha"]


def test_by_ensemble_without_ensembles_and_unequal_ensembles(make_run):
    run = make_run(n_ens=2, walkers=3)
    plain = run.copy()
    plain["posterior"] = run["posterior"].to_dataset().drop_vars("ensemble")
    assert by_ensemble(plain)["posterior"].sizes["chain"] == 6  # each walker its own
    odd = run.copy()
    odd["posterior"] = (
        run["posterior"].to_dataset().assign_coords(ensemble=("chain", [0, 0, 0, 0, 1, 1]))
    )
    with pytest.raises(ValueError, match="unequal size"):
        by_ensemble(odd)
    with pytest.raises(ValueError, match="nope"):
        by_ensemble(run, ["nope"])


def test_scalar_names_and_units(make_run):
    assert scalar_names(make_run()) == list(NAMES)
    assert parameter_label("psd_b") == "psd_b (µm)"
    assert parameter_label("psd_A_G") == "psd_A_G (1/sr)"
    assert parameter_label("kd_R") == "kd_R"  # dimensionless: no "(1)"
    assert parameter_label("sigma_rms") == "sigma_rms (µm)"
    assert parameter_label("mystery") == "mystery"


def test_trace_one_line_per_ensemble(make_run):
    run = make_run(n_ens=3, walkers=4, draws=20)
    pc = plot_trace(run)
    assert isinstance(pc, PlotCollection)
    traces = pc.viz.children["trace"]
    grouped = by_ensemble(run)["posterior"]
    for name in NAMES:
        lines = list(traces[name].values)
        assert len(lines) == 3  # one per ensemble, not one per walker (12)
        assert len({to_rgba(ln.get_color()) for ln in lines}) == 3
        for e, ln in enumerate(lines):
            np.testing.assert_array_equal(ln.get_ydata(), grouped[name].values[e])
        assert lines[0].axes.get_ylabel() == parameter_label(name)
        assert lines[0].axes.get_xlabel().startswith("draw (kept step")
    (legend,) = [lg for lg in figure(pc).legends]
    assert legend.get_title().get_text() == "ensemble"
    assert [t.get_text() for t in legend.get_texts()] == ["0", "1", "2"]
    ungrouped = plot_trace(run, var_names=["alpha"], grouped=False)
    assert len(ungrouped.viz.children["trace"]["alpha"].values) == 12


def test_trace_accepts_a_run_object_and_checks_names(make_run):
    run = SimpleNamespace(tree=make_run())  # bb.Run-like: anything with .tree
    pc = plot_trace(run, var_names=["alpha"])
    assert list(pc.viz.children["trace"].data_vars) == ["alpha"]
    with pytest.raises(ValueError, match="nope"):
        plot_trace(run, var_names=["nope"])


def test_rank_one_ecdf_per_ensemble(make_run):
    pc = plot_rank(make_run(n_ens=3, walkers=4, draws=30))
    axes = axes_of(pc)
    assert list(axes) == list(NAMES)
    ecdf = pc.viz.children["ecdf_lines"]
    for name in NAMES:
        assert len(ecdf[name].values) == 3
        assert len({to_rgba(ln.get_color()) for ln in ecdf[name].values}) == 3
        assert axes[name].get_title() == parameter_label(name)
    (legend,) = figure(pc).legends
    assert legend.get_title().get_text() == "ensemble" and len(legend.get_texts()) == 3


def test_forest_standardised_one_interval_per_ensemble(make_run):
    run = make_run(n_ens=3, walkers=4, draws=30, shift=0.01)  # ensemble e: alpha + 0.01 e
    pc = plot_forest(run)
    twigs = pc.viz.children["twig"]
    for name in NAMES:
        assert len(twigs[name].values) == 3
        assert len({to_rgba(ln.get_color()) for ln in twigs[name].values}) == 3
    (legend,) = figure(pc).legends
    assert [t.get_text() for t in legend.get_texts()] == ["0", "1", "2"]
    forest_ax = pc.viz["plot"].sel(column="forest").item()
    assert forest_ax.get_xlabel() == "(value − pooled mean) / pooled sd"
    centres = [np.mean(ln.get_xdata()) for ln in twigs["alpha"].values]
    assert centres[0] < -0.8 and abs(centres[1]) < 0.3 and centres[2] > 0.8  # in pooled sds
    natural = plot_forest(run, var_names=["psd_b"], standardize=False)
    (twig,) = natural.viz.children["twig"]["psd_b"].values[:1]
    assert 1.8 < np.mean(twig.get_xdata()) < 2.2  # µm


def test_rhat_over_ensembles_flags_disagreeing_ensembles(make_run):
    agree = plot_rhat(make_run(n_ens=3, walkers=4, draws=30))
    split = plot_rhat(make_run(n_ens=3, walkers=4, draws=30, shift=0.01))
    for pc, worst in ((agree, (0.99, 1.05)), (split, (2.0, np.inf))):
        (ax,) = figure(pc).axes
        assert "rhat" in ax.get_title()
        ecdf = max(ax.get_lines(), key=lambda ln: len(ln.get_xdata()))
        assert worst[0] < np.max(ecdf.get_xdata()) < worst[1]


def test_ess_per_parameter_on_the_walkers(make_run):
    pc = plot_ess(make_run(n_ens=2, walkers=4, draws=40))
    axes = axes_of(pc)
    assert [a.get_title() for a in axes.values()] == [parameter_label(n) for n in NAMES]


def truth_lines(ax):
    return [ln for ln in ax.get_lines() if to_rgba(ln.get_color()) == to_rgba(TRUTH_COLOUR)]


def test_marginals_with_truths(make_run):
    pc = plot_marginals(make_run())
    axes = axes_of(pc)
    for name, ax in axes.items():
        lines = truth_lines(ax)
        if name in TRUTH:
            assert len(lines) == 1 and lines[0].get_xdata()[0] == pytest.approx(TRUTH[name])
        else:  # sigma0 has no true value
            assert not lines
    assert not any(
        truth_lines(ax) for ax in axes_of(plot_marginals(make_run(), truths={})).values()
    )


def test_marginals_draw_into_a_given_plot_collection(make_run):
    run = make_run()
    target = PlotCollection.wrap(
        run["posterior"].to_dataset()[["alpha", "psd_b"]], cols=["__variable__"],
        backend="matplotlib",
    )  # fmt: skip
    assert plot_marginals(run, var_names=["alpha", "psd_b"], plot_collection=target) is target
    assert len(figure(target).axes) == 2
    assert not any(truth_lines(a) for a in axes_of(plot_marginals(make_run(truth=False))).values())


def test_pair_grid_labels_and_truths(make_run):
    pm = plot_pair(make_run())
    assert isinstance(pm, PlotMatrix)
    names = [n for n in NAMES if n != "sigma0"]
    grid = pm.viz["plot"]
    assert grid.shape == (3, 3)
    bottom = [grid.isel(row_index=2, col_index=j).item().get_xlabel() for j in range(3)]
    assert bottom == [parameter_label(n) for n in names]
    for i, n in enumerate(names):  # the truth: a vertical line on each diagonal panel
        xs = [ln.get_xdata()[0] for ln in truth_lines(grid.isel(row_index=i, col_index=i).item())]
        assert xs == [pytest.approx(TRUTH[n])]
    assert "truth" in figure(pm).get_suptitle()
    assert plot_pair(make_run(), var_names=["alpha", "sigma0"]).viz["plot"].shape == (2, 2)


def test_pair_of_a_full_model_is_not_refused(make_run):
    """11 physical parameters: 121 panels, over arviz-plots' default limit of 40."""
    import xarray as xr

    run = make_run(draws=20)
    post = run["posterior"].to_dataset()
    wide = xr.Dataset({f"p{i}": post["alpha"] + i for i in range(7)}, coords=post.coords)
    tree = xr.DataTree.from_dict({"/": xr.Dataset(attrs=dict(run.attrs)), "posterior": wide})
    assert plot_pair(tree, truths={}).viz["plot"].shape == (7, 7)
