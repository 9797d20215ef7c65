"""The predictive check's maps are the Predictive's arrays, per channel, on the right axes."""

from types import SimpleNamespace

import numpy as np
from matplotlib.collections import QuadMesh
from matplotlib.figure import Figure

from bayesbrdf.plots import plot_ppc


def panels(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_visible()]


def test_ppc_maps_per_channel(predictive):
    pred = predictive
    fig = plot_ppc(pred)
    axes = panels(fig)
    assert len(axes) == 9
    for i, ax in enumerate(axes):
        ch = "RGB"[i // 3]
        assert ax.get_title().startswith(f"{ch}: ")
        assert ax.get_xlabel() == "θd (degrees)" and ax.get_ylabel().startswith("θh (degrees")
        assert ax.get_xlim() == (0.0, 90.0) and ax.get_ylim() == (0.0, 90.0)
        (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
        data = mesh.get_array()
        obs = pred.observed[..., i // 3]
        assert data.shape == (90, 90)
        np.testing.assert_array_equal(np.ma.getmaskarray(data), ~obs)
        expected = (pred.y, pred.m, pred.z)[i % 3][..., i // 3]
        if i % 3 < 2:
            expected = expected / np.log(10.0)
        np.testing.assert_allclose(data[obs], expected[obs])
        if i % 3 < 2:  # observed and model share one colour scale
            assert mesh.get_clim() == panels(fig)[3 * (i // 3)].collections[0].get_clim()
        else:
            assert mesh.get_clim() == (-4.0, 4.0)
    assert "observed y" in axes[0].get_title() and "model" in axes[1].get_title()
    z = pred.z[..., 0][pred.observed[..., 0]]
    assert f"rms {np.sqrt(np.mean(z**2)):.2f}" in axes[2].get_title()
    labels = {ax.get_ylabel() for ax in fig.axes if ax.get_label() == "<colorbar>"}
    assert "(y − m) / s" in labels
    assert fig.get_suptitle().startswith("posterior predictive check: synthetic:test (8 ")


def test_ppc_into_a_given_figure(predictive):
    target = Figure()
    assert plot_ppc(predictive, fig=target) is target
    assert len(panels(target)) == 9


def test_a_run_is_turned_into_its_predictive_maps(predictive, make_run, monkeypatch):
    import bayesbrdf.prediction

    calls = []

    def fake(tree, reduced, *, n_draws, seed):
        calls.append((tree, reduced, n_draws, seed))
        return predictive

    monkeypatch.setattr(bayesbrdf.prediction, "reduced_predictive", fake)
    run = make_run()
    fig = plot_ppc(SimpleNamespace(tree=run), n_draws=8, seed=3)
    assert calls == [(run, None, 8, 3)] and len(panels(fig)) == 9
